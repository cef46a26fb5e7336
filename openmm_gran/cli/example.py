"""The quick-start job of the README: gas -> frictionless isotropic compression to a
pressure -> friction switched on -> equilibrium -> state file + rerun recording."""

from __future__ import annotations

import contextlib
import math
import os
import sys
import tempfile
import time
from pathlib import Path

from openmm_gran.analysis.measures import coordination_measures
from openmm_gran.engine.cell import Loading
from openmm_gran.engine.simulation import Simulation
from openmm_gran.files.state_file import _commit, check_writable, save_state
from openmm_gran.state.packing import granular_gas
from openmm_gran.state.state import ContactModel


def check_example_arguments(
    grains: int, pressure: float, inertial_number: float, friction: float, damping: float
) -> None:
    """ValueError naming the first bad argument (before any file or directory is made):
    ``grains`` (-) an integer >= 2, ``pressure`` (Pa) > 0, ``inertial_number`` (-) > 0,
    ``friction`` (-, the contact friction coefficient) >= 0, ``damping`` (-, the damping
    ratio) >= 0."""
    if int(grains) != grains or grains < 2:
        raise ValueError(f"--grains must be an integer >= 2, got {grains}")
    if not (math.isfinite(pressure) and pressure > 0):
        raise ValueError(f"--pressure must be > 0 Pa, got {pressure:g}")
    if not (math.isfinite(inertial_number) and inertial_number > 0):
        raise ValueError(f"--inertial-number must be > 0, got {inertial_number:g}")
    if not (math.isfinite(friction) and friction >= 0):
        raise ValueError(f"friction must be >= 0, got {friction:g}")
    if not (math.isfinite(damping) and damping >= 0):
        raise ValueError(f"damping ratio must be >= 0, got {damping:g}")


def run_example(
    grains: int = 300,
    pressure: float = 1e4,
    out: str = "example_out",
    seed: int = 0,
    platform: str = "auto",
    inertial_number: float = 1e-2,
    overwrite: bool = False,
    friction: float = 0.3,
    damping: float = 0.5,
) -> dict:
    """Run the example; returns the printed summary as a dict (SI units).

    The arguments are checked before anything is made; the outputs appear only when the
    run completes (the recording is written under a temporary name and renamed), so that
    a refused, failed or interrupted run leaves neither a file nor a directory it made."""
    check_example_arguments(grains, pressure, inertial_number, friction, damping)
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise FileExistsError(f"{out}: is a file, not an output directory")
    h5, rrd = out / "example.h5", out / "example.rrd"
    if out.is_dir():
        check_writable(h5, overwrite)
        check_writable(rrd, overwrite)
    made = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=out, prefix=".example.rrd.", suffix=".tmp")
    os.close(fd)
    os.unlink(tmp)  # the recorder makes it
    try:
        summary = _run(
            grains,
            pressure,
            h5,
            rrd,
            Path(tmp),
            seed,
            platform,
            inertial_number,
            overwrite,
            friction,
            damping,
        )
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if made:
            with contextlib.suppress(OSError):
                out.rmdir()  # only when empty: nothing else is removed
        raise
    return summary


def _run(
    grains, pressure, h5, rrd, tmp, seed, platform, inertial_number, overwrite, friction, damping
) -> dict:
    t0 = time.time()
    gas = granular_gas(grains, 0.3, seed=seed, contact_model=ContactModel(0.0, damping))
    sim = Simulation(gas, platform=platform, loading=Loading.isotropic(pressure, inertial_number))
    print(
        f"{grains} glass beads (d = 1 mm), gas at Φ = {gas.solid_fraction:.3f}, "
        f"compressing to {pressure:.4g} Pa on {sim.platform}, dt = {sim.dt:.3g} s",
        file=sys.stderr,
    )
    sim.record(tmp, every=2000)
    try:
        steps = int(2e5 * max(1.0, 1e-3 / inertial_number))
        sim.run_until(
            lambda s: s.equilibrium(1e-3, 1e-2, 1e-4).ok,
            max_steps=10 * steps,
            check_every=2000,
            progress=True,
            desc="compressing (μ = 0)",
        )
        sim.set_friction(friction)
        rep = sim.equilibrate(
            max_steps=steps,
            stress_tol=1e-3,
            force_tol=1e-3,
            kinetic_tol=1e-5,
            check_every=2000,
            progress=True,
        )
    finally:
        sim.close_recording()
    st = sim.state()
    c = sim.contacts()
    cm = coordination_measures(c.pairs, grains, frictionless=False)
    dims = sim.dimensionless()
    summary = {
        "grains": grains,
        "solid_fraction": st.solid_fraction,
        "coordination": 2 * len(c) / grains,
        "backbone_coordination": cm["z_star"],
        "rattler_fraction": cm["x0"],
        "pressure": sim.pressure(),
        "kappa": dims["kappa"],
        "friction": friction,
        "damping_ratio": damping,
        "equilibrium": rep.ok,
        "steps": sim.step_count,
        "wall_seconds": time.time() - t0,
    }
    st.extras["example"] = {k: float(v) for k, v in summary.items()}
    save_state(st, h5, overwrite=overwrite)
    _commit(str(tmp), rrd, overwrite)
    print(
        f"Φ = {summary['solid_fraction']:.4f}   z = {summary['coordination']:.3f}   "
        f"z* = {summary['backbone_coordination']:.3f}   x0 = {summary['rattler_fraction']:.3f}"
        f"   P = {summary['pressure']:.5g} Pa   κ = {summary['kappa']:.4g}"
    )
    print(
        f"equilibrium: {'yes' if rep.ok else 'NO'} after {sim.step_count} steps "
        f"({summary['wall_seconds']:.0f} s); wrote {h5} and {rrd} "
        f"(open it with: rerun {rrd})"
    )
    if not rep.ok:
        print(f"warning: not equilibrated within the step budget: {rep}", file=sys.stderr)
    return summary
