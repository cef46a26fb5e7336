"""What a study directory holds: the columns of results.csv and the names of the files a
task writes (shared by the driver, the tasks and the report, :mod:`protocols.study`)."""

from __future__ import annotations

#: results.csv columns (those of absent sections are left out)
RESULT_COLUMNS = {
    "study": [
        "recipe",
        "pressure",
        "seed",
        "grains",
        "phi",
        "e",
        "z",
        "z_star",
        "x0",
        "x2",
        "z_star_star",
        "kappa",
        "measured_pressure",
        "c2",
        "A2",
        "A4",
        "f2",
        "k0_estimate",
        "stress_ratio",
        "Z_1_3",
        "Z_tilde_5_3",
        "equilibrated",
        "assembly_steps",
        "assembly_seconds",
    ],
    "moduli": ["bulk_modulus", "shear_modulus", "B_voigt", "G_voigt", "G_voigt_spin", "B_reuss"],
    "triaxial": [
        "peak_q_over_sigma3",
        "eps_axial_at_peak",
        "eps_vol_at_peak",
        "q_over_sigma3_final",
        "eps_vol_final",
        "triaxial_steps",
        "triaxial_seconds",
    ],
    "probes": ["min_normalized_second_order_work", "plastic_directions", "plastic_modulus"],
    "fluctuation": [
        "theta0",
        "theta0_overlap",
        "k0",
        "k_fit_a",
        "k_fit_b",
        "k_fit_c",
        "k_fit_rms",
        "w2_vanishing_measured",
        "w2_direction_measured",
        "w2_vanishing_model",
        "w2_direction_model",
    ],
    "tail": ["failed_tasks"],
}


def stop_file(k: int) -> str:
    """The k-th creep-stop state in a triaxial task's directory."""
    return f"stops/stop-{k:02d}.h5"
