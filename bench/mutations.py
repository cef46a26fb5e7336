"""Mutation audit of the test suite (development tool, not run in CI).

Each mutation is a named list of edits (file, exact source snippet, replacement) that
introduces one deliberate physics error. For every mutation the repository is copied to a
temporary directory (the working tree is never edited), the edits are applied there, and the
test files listed with the mutation are run in the copy (PYTHONPATH pointing at it, numba's
cache disabled so that compiled kernels are rebuilt from the mutated source). A mutation is

* killed   — at least one of its test files failed (the suite caught the error);
* survived — every test passed (a hole in the suite);
* stale    — a snippet was not found (the code was restructured: re-target the snippet);
* timeout  — the tests ran past --timeout (counted as killed: an infinite loop is caught).

Score = killed / (killed + survived); stale mutations are reported apart.

    nice python bench/mutations.py                 # all mutations
    nice python bench/mutations.py --only sign_ft_numba,estar_x1.2 --json out.json
    python bench/mutations.py --list

Every mutation names a subset of the test files, those that should catch it, to keep a run
to ~1 minute per mutation on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LAW = "openmm_gran/contact/numpy_law.py"  # NumPy form: geometry, torques, stresses
MODELS = "openmm_gran/models"  # the sub-model formulas, written once
CONSTS = "openmm_gran/contact/law.py"  # pair constants, the frictionless/sliding answers
NUMBA = "openmm_gran/engine/backends/numba_kernel.py"  # the kinematics template of the Numba step
OMM = "openmm_gran/engine/backends/openmm_backend.py"

CONTACT_TESTS = ["tests/test_theory_contact.py", "tests/test_collisions.py"]
ENGINE_TESTS = CONTACT_TESTS + ["tests/test_engine.py"]
PROBE_TESTS = [
    "tests/test_theory_probes.py",
    "tests/test_probes_moduli.py",
    "tests/test_probes_network_rigidity.py",
]
TESTS_2D = ["tests/test_2d_engine.py"]


@dataclass
class Mutation:
    name: str
    description: str
    edits: list  # [(file, snippet, replacement)], each snippet must be unique
    tests: list = field(default_factory=lambda: list(ENGINE_TESTS))


MUTATIONS = [
    # ---- the ten errors of issue 11
    Mutation(
        "no_unload_rescale",
        "Mindlin unloading rescale sqrt(h/h_o) dropped (the one formula: every backend)",
        [
            (
                f"{MODELS}/tangential.py",
                '"rescale": "select(step(h-ho), 1.0, sqrt(h/ho))"',
                '"rescale": "1.0 + 0.0*h"',
            ),
        ],
        CONTACT_TESTS,
    ),
    Mutation(
        "lever_arm_R",
        "lever arm R instead of R - h/2 (all three)",
        [
            (
                LAW,
                "return np.where(t, ri - 0.5 * h, 0.0), np.where(t, rj - 0.5 * h, 0.0)",
                "return np.where(t, ri + 0.0 * h, 0.0), np.where(t, rj + 0.0 * h, 0.0)",
            ),
            (
                NUMBA,
                "li = ri - 0.5 * h\n        lj = rj - 0.5 * h",
                "li = ri - 0.0 * h\n        lj = rj - 0.0 * h",
            ),
            (
                OMM,
                'D("li", f"select(touch,ri-0.5*{h},0)"), D("lj", f"select(touch,rj-0.5*{h},0)")',
                'D("li", f"select(touch,ri-0*{h},0)"), D("lj", f"select(touch,rj-0*{h},0)")',
            ),
        ],
        CONTACT_TESTS,
    ),
    Mutation(
        "sign_ft_numba",
        "sign of the tangential force flipped (Numba)",
        [
            (
                NUMBA,
                "fx = (f_n + fcoh) * nx + sx\n        fy = (f_n + fcoh) * ny + sy\n"
                "        fz = (f_n + fcoh) * nz + sz",
                "fx = (f_n + fcoh) * nx - sx\n        fy = (f_n + fcoh) * ny - sy\n"
                "        fz = (f_n + fcoh) * nz - sz",
            ),
        ],
        CONTACT_TESTS,
    ),
    Mutation(
        "estar_x1.2",
        "E* x 1.2",
        [
            (
                CONSTS,
                "estar = 1.0 / ((1 - nu_i**2) / E_i + (1 - nu_j**2) / E_j)",
                "estar = 1.2 / ((1 - nu_i**2) / E_i + (1 - nu_j**2) / E_j)",
            ),
        ],
        CONTACT_TESTS,
    ),
    Mutation(
        "k2_no_tangential",
        "tangential-force part of K(2) dropped",
        [
            (
                "probes/stiffness.py",
                "if layout.rotations and np.any(ft):",
                "if False and layout.rotations and np.any(ft):",
            ),
        ],
        PROBE_TESTS,
    ),
    Mutation(
        "rigidity_Ri_for_j",
        "R_i used for grain j's rotation in G",
        [
            (
                "probes/rigidity.py",
                "vals += [(Ri[:, None] * nxv).ravel(), (Rj[:, None] * nxv).ravel()]",
                "vals += [(Ri[:, None] * nxv).ravel(), (Ri[:, None] * nxv).ravel()]",
            ),
        ],
        PROBE_TESTS,
    ),
    Mutation(
        "voigt_gv_coefficient",
        "Voigt G_V = (6 + 9 alpha)/10 B_V coefficient changed",
        [
            (
                "probes/estimates.py",
                "GV = (6 + 9 * alpha) / 10 * BV",
                "GV = (6 + 8 * alpha) / 10 * BV",
            ),
        ],
        PROBE_TESTS,
    ),
    Mutation(
        "voigt_spin_term",
        "spin term of C_Voigt (Eq. 29) replaced by the no-spin Eq. 28",
        [
            (
                "probes/estimates.py",
                "alpha * A[p] * A[q] / (A[p] + A[q]))",
                "0.25 * alpha * (A[p] + A[q]))",
            ),
        ],
        PROBE_TESTS,
    ),
    Mutation(
        "voigt_discrete_spin",
        "optimal common spin of the discrete Voigt bound dropped",
        [
            (
                "probes/estimates.py",
                "CVs = CV - Kwe.T @ np.linalg.lstsq(Kww, Kwe, rcond=None)[0] / net.volume",
                "CVs = CV.copy()",
            ),
        ],
        PROBE_TESTS,
    ),
    Mutation(
        "reuss_no_ft",
        "F_T term of the discrete Reuss bound dropped",
        [
            (
                "probes/estimates.py",
                "w = fn**2 / kn + np.where(kt > 0, ft2 / np.where(kt > 0, kt, 1), 0)",
                "w = fn**2 / kn",
            ),
        ],
        PROBE_TESTS,
    ),
    Mutation(
        "kinetic_stress_sign",
        "sign of the kinetic stress flipped",
        [
            (
                LAW,
                'return np.einsum("i,ia,ib->ab", mass, v, v) / volume',
                'return -np.einsum("i,ia,ib->ab", mass, v, v) / volume',
            ),
        ],
        CONTACT_TESTS,
    ),
    Mutation(
        "damping_1.8",
        "damping 2 zeta -> 1.8 zeta (the one formula: every backend)",
        [
            (
                f"{MODELS}/damping.py",
                '"force": "-2*zeta*sqrt(ms*kn)*dn/gdt"',
                '"force": "-1.8*zeta*sqrt(ms*kn)*dn/gdt"',
            ),
        ],
        CONTACT_TESTS,
    ),
    # ---- further mutations of the contact law and the engine
    Mutation(
        "reuss_formula_no_ft",
        "r_TN^2/alpha_T term of Z~(5/3) (Eq. 13) dropped",
        [
            (
                "probes/estimates.py",
                "Zt = np.mean(fn ** (5 / 3) * (1 + rtn**2 / alpha))",
                "Zt = np.mean(fn ** (5 / 3) * (1 + 0 * rtn**2 / alpha))",
            ),
        ],
        PROBE_TESTS,
    ),
    Mutation(
        "hertz_exponent",
        "Hertz force k_H h^1.5 -> k_H h^1.45 (the one formula)",
        [
            (f"{MODELS}/normal.py", '"force": "kh*h*sqrt(h)"', '"force": "kh*h**1.45"'),
        ],
        ENGINE_TESTS,
    ),
    Mutation(
        "gstar_factor",
        "G* of Mindlin: 2(2-nu)(1+nu) -> 2(2-nu)(1+nu)*1.1",
        [
            (
                CONSTS,
                "gstar = 1.0 / (2 * (2 - nu_i) * (1 + nu_i) / E_i"
                " + 2 * (2 - nu_j) * (1 + nu_j) / E_j)",
                "gstar = 1.0 / (2.2 * (2 - nu_i) * (1 + nu_i) / E_i"
                " + 2.2 * (2 - nu_j) * (1 + nu_j) / E_j)",
            ),
        ],
        CONTACT_TESTS + ["tests/test_probes_moduli.py"],
    ),
    Mutation(
        "rstar_sum",
        "R* = R_i R_j/(R_i + R_j) -> R_i R_j/(R_i + R_j) * (R_i/R_j)^0.1",
        [
            (
                CONSTS,
                "rstar = ri * rj / (ri + rj)",
                "rstar = ri * rj / (ri + rj) * (ri / rj) ** 0.1",
            ),
        ],
        CONTACT_TESTS + ["tests/test_theory_probes.py"],
    ),
    Mutation(
        "coulomb_cap_1.1",
        "Coulomb cap mu F_N -> 1.1 mu F_N (Numba)",
        [
            (NUMBA, "cap = mu * f_n", "cap = 1.1 * mu * f_n"),
        ],
        CONTACT_TESTS,
    ),
    Mutation(
        "damping_tensile",
        "damping allowed to make the contact tensile (Numba)",
        [
            (NUMBA, "f_n = 0.0 if f_n < 0.0 else f_n", "f_n = 0.0 if f_n < -1e300 else f_n"),
        ],
        CONTACT_TESTS,
    ),
    Mutation(
        "no_objective_rotation",
        "tangential force not rotated with the pair (Numba)",
        [
            (
                NUMBA,
                "s1x = s0x + qx\ns1y = s0y + qy\ns1z = s0z + qz",
                "s1x = s0x + 0 * qx\ns1y = s0y + 0 * qy\ns1z = s0z + 0 * qz",
            ),
        ],
        ENGINE_TESTS,
    ),
    Mutation(
        "torque_sign_numba",
        "torques applied with the wrong sign (Numba scatter)",
        [
            (NUMBA, "ti[0, c] = -(lit * tx)", "ti[0, c] = (lit * tx)"),
        ],
        ENGINE_TESTS,
    ),
    Mutation(
        "kt_ratio",
        "K_T = alpha_T K_N with alpha_T = 4G*/E* -> 3G*/E*",
        [
            (CONSTS, "alpha_t = 4.0 * gstar / estar", "alpha_t = 3.0 * gstar / estar"),
        ],
        CONTACT_TESTS + ["tests/test_probes_moduli.py"],
    ),
    # ---- the contact model: cohesion, restitution, the one "frictionless" answer
    Mutation(
        "capillary_f0",
        "capillary force at contact 2 pi R~ gamma cos -> 1.8 pi ...",
        [
            (
                f"{MODELS}/cohesion.py",
                "f0 = 2.0 * math.pi * rt * surface_tension",
                "f0 = 1.8 * math.pi * rt * surface_tension",
            ),
        ],
        ["tests/test_contact_model.py"],
    ),
    Mutation(
        "capillary_rupture",
        "rupture distance (1 + theta/2) V^1/3 -> (1 + theta) V^1/3",
        [
            (
                f"{MODELS}/cohesion.py",
                "(1.0 + 0.5 * contact_angle) * volume ** (1.0 / 3.0)",
                "(1.0 + contact_angle) * volume ** (1.0 / 3.0)",
            ),
        ],
        ["tests/test_contact_model.py"],
    ),
    Mutation(
        "capillary_decay",
        "bridge force decay 1/sqrt(1 + a/D^2) -> 1/sqrt(1 + a/D)",
        [
            (
                f"{MODELS}/cohesion.py",
                '"distant_force": "-cf*(1.0 - 1.0/sqrt(1.0 + ca/(g*g)))"',
                '"distant_force": "-cf*(1.0 - 1.0/sqrt(1.0 + ca/g))"',
            ),
        ],
        ["tests/test_contact_model.py"],
    ),
    Mutation(
        "restitution_map",
        "zeta <-> e map: damping coefficient sqrt(1.5) dropped",
        [
            (
                f"{MODELS}/damping.py",
                "f = hp ** 1.5 + 2.0 * zeta * math.sqrt(1.5) * hp ** 0.25 * v",
                "f = hp ** 1.5 + 2.0 * zeta * hp ** 0.25 * v",
            ),
        ],
        ["tests/test_contact_model.py"],
    ),
    Mutation(
        "mu0_not_frictionless",
        "mu = 0 with tangential mindlin not frictionless",
        [
            (
                CONSTS,
                "return (not self.tangential.active) or self.model.friction == 0",
                "return not self.tangential.active",
            ),
        ],
        ["tests/test_contact_model.py"],
    ),
    Mutation(
        "contact_stress_transpose",
        "contact stress F_b r_a instead of F_a r_b",
        [
            (
                LAW,
                'return np.einsum("ca,cb->ab", fc, r) / volume',
                'return np.einsum("cb,ca->ab", fc, r) / volume',
            ),
        ],
        ["tests/test_measures.py", "tests/test_engine.py", "tests/test_theory_contact.py"],
    ),
    Mutation(
        "k2_normal_sign",
        "normal-force part of K(2) with the wrong sign",
        [
            ("probes/stiffness.py", "K2 = -(D.T @ Pb @ D)", "K2 = (D.T @ Pb @ D)"),
        ],
        PROBE_TESTS,
    ),
    Mutation(
        "k2_pivot_factor",
        "pivoting term of K(2): 1/2 -> 1",
        [
            (
                "probes/stiffness.py",
                "vals.append((0.5 * nxf[:, a][:, None] * n).ravel())",
                "vals.append((1.0 * nxf[:, a][:, None] * n).ravel())",
            ),
        ],
        PROBE_TESTS,
    ),
    Mutation(
        "strain_coeff_shear",
        "shear strain coefficient 1/2 -> 1 in G",
        [
            (
                "probes/rigidity.py",
                "0.5 * (v[:, 0] * r[:, 1] + v[:, 1] * r[:, 0])",
                "1.0 * (v[:, 0] * r[:, 1] + v[:, 1] * r[:, 0])",
            ),
        ],
        PROBE_TESTS,
    ),
    # ---- 2D (issue 9): disks, the linear law, the planar engine
    Mutation(
        "disk_inertia_2_5",
        "disk moment of inertia (2/5) m R^2 instead of m R^2/2",
        [
            ("openmm_gran/state/state.py", "(0.5 if self.dimension == 2 else 0.4)", "0.4"),
        ],
        TESTS_2D,
    ),
    Mutation(
        "disk_mass",
        "disk mass rho_a pi R^2 x 1.05",
        [
            (
                "openmm_gran/state/state.py",
                "return self.grain_density * np.pi * self.radius**2",
                "return 1.05 * self.grain_density * np.pi * self.radius**2",
            ),
        ],
        TESTS_2D,
    ),
    Mutation(
        "area_with_thickness",
        "2D cell area replaced by the embedding volume",
        [
            (
                "openmm_gran/engine/simulation.py",
                "return float(np.prod(self.backend.pull().lengths[: self.dimension]))",
                "return float(np.prod(self.backend.pull().lengths))",
            ),
        ],
        TESTS_2D,
    ),
    Mutation(
        "linear_force",
        "linear normal force K_N h x 1.02 (the one formula)",
        [
            (f"{MODELS}/normal.py", '"force": "kh*h",', '"force": "1.02*kh*h",'),
        ],
        TESTS_2D,
    ),
    Mutation(
        "linear_energy",
        "linear elastic energy K_N h^2/2 -> 0.45 K_N h^2",
        [
            (f"{MODELS}/normal.py", '"energy": "0.5*kh*h*h",', '"energy": "0.45*kh*h*h",'),
        ],
        TESTS_2D,
    ),
    Mutation(
        "linear_restitution_textbook",
        "e(zeta) of the linear law: the textbook "
        "exp(-zeta pi/sqrt(1-zeta^2)) of a dashpot that pulls",
        [
            (
                f"{MODELS}/damping.py",
                "return math.exp(-2.0 * math.atan(y) / y)",
                "return math.exp(-math.pi / y)",
            ),
        ],
        TESTS_2D,
    ),
    Mutation(
        "rattlers_2d_rule",
        "frictionless rattler rule d + 1 -> 4 in 2D",
        [
            (
                "openmm_gran/analysis/measures.py",
                "k = ((dimension + 1) if frictionless else 2)",
                "k = (4 if frictionless else 2)",
            ),
        ],
        TESTS_2D,
    ),
    Mutation(
        "inertial_number_2d",
        "2D strain-rate bound sqrt(m/(a sigma)) instead of sqrt(m/sigma)",
        [
            (
                "openmm_gran/engine/cell.py",
                "scale = mean_diameter ** (int(dimension) - 2)",
                "scale = mean_diameter",
            ),
        ],
        TESTS_2D,
    ),
    # ---- issue 26: the tests the audit showed missing (servo bound, kernel objectivity,
    # the coefficients of the fluctuation model)
    Mutation(
        "servo_bound_x10",
        "servo strain-rate bound I sqrt(a P/m) x 10",
        [
            (
                "openmm_gran/engine/cell.py",
                "return self.max_inertial_number / np.sqrt(mean_mass / (scale * stress_scale))",
                "return 10 * self.max_inertial_number"
                " / np.sqrt(mean_mass / (scale * stress_scale))",
            ),
        ],
        ["tests/test_servo_bound.py"],
    ),
    Mutation(
        "servo_bound_2d",
        "2D servo bound sqrt(m/(a sigma)) instead of sqrt(m/sigma)",
        [
            (
                "openmm_gran/engine/cell.py",
                "scale = mean_diameter ** (int(dimension) - 2)",
                "scale = mean_diameter",
            ),
        ],
        ["tests/test_servo_bound.py"],
    ),
    Mutation(
        "servo_median_mass",
        "servo bound with the median grain mass, not the mean",
        [
            (
                "openmm_gran/engine/simulation.py",
                "self.mean_mass = float(state.mass.mean())",
                "self.mean_mass = float(np.median(state.mass))",
            ),
        ],
        ["tests/test_servo_bound.py"],
    ),
    Mutation(
        "servo_follow_factor",
        "stress axes follow 1x (not 2x) the prescribed rates",
        [
            (
                "openmm_gran/engine/cell.py",
                "mean_diameter, dimension), 2 * driven",
                "mean_diameter, dimension), 1 * driven",
            ),
        ],
        ["tests/test_servo_bound.py"],
    ),
    Mutation(
        "twist_numba",
        "twist (psi.n) left out of the rotation of F_T (Numba)",
        [
            (NUMBA, "tw = 0.5 * ((psi[i, 0]", "tw = 0.0 * ((psi[i, 0]"),
        ],
        ["tests/test_kernel_objectivity.py"],
    ),
    Mutation(
        "no_objective_rotation_k",
        "tangential force not rotated with the pair (Numba), against the kernel objectivity test",
        [
            (
                NUMBA,
                "s1x = s0x + qx\ns1y = s0y + qy\ns1z = s0z + qz",
                "s1x = s0x + 0 * qx\ns1y = s0y + 0 * qy\ns1z = s0z + 0 * qz",
            ),
        ],
        ["tests/test_kernel_objectivity.py"],
    ),
    Mutation(
        "midstep_normal_numba",
        "rotation term of Delta with n, not (n + n_o)/2 (Numba)",
        [
            (
                NUMBA,
                "_cross(ax, ay, az, 0.5 * (nx + nox), 0.5 * (ny + noy), 0.5 * (nz + noz))",
                "_cross(ax, ay, az, nx, ny, nz)",
            ),
        ],
        ["tests/test_kernel_objectivity.py"],
    ),
    Mutation(
        "twist_openmm",
        "twist (psi.n) left out of the rotation of F_T (OpenMM)",
        [
            (OMM, 'hpsi = D("hpsi", f"0.5*{_dot(', 'hpsi = D("hpsi", f"0.0*{_dot('),
        ],
        ["tests/test_kernel_objectivity.py"],
    ),
    Mutation(
        "no_objective_rotation_openmm",
        "tangential force not rotated (OpenMM)",
        [
            (
                OMM,
                'sa = [f"({x}+{y})" for x, y in zip(s, _cross(phi, s))]',
                'sa = [f"({x}+0*{y})" for x, y in zip(s, _cross(phi, s))]',
            ),
        ],
        ["tests/test_kernel_objectivity.py"],
    ),
    Mutation(
        "midstep_normal_openmm",
        "rotation term of Delta with n, not (n + n_o)/2 (OpenMM)",
        [
            (
                OMM,
                'nm = [f"(0.5*({c}+{o}))" for c, o in zip(n, no)]',
                'nm = [f"({c})" for c, o in zip(n, no)]',
            ),
        ],
        ["tests/test_kernel_objectivity.py"],
    ),
    Mutation(
        "eta1_10pct",
        "eta1 of [LaRagione2024] x 1.1",
        [
            ("probes/fluctuation.py", "e1 = p * f * a1", "e1 = 1.1 * p * f * a1"),
        ],
        ["tests/test_fluctuation_coefficients.py"],
    ),
    Mutation(
        "eta2_10pct",
        "eta2 of [LaRagione2024] x 1.1",
        [
            (
                "probes/fluctuation.py",
                "e2 = p * f * a2 - 2 * p * b2 * a4",
                "e2 = 1.1 * (p * f * a2 - 2 * p * b2 * a4)",
            ),
        ],
        ["tests/test_fluctuation_coefficients.py"],
    ),
    Mutation(
        "eta2_10pct_old_tests",
        "eta2 x 1.1 against the older fluctuation tests only",
        [
            (
                "probes/fluctuation.py",
                "e2 = p * f * a2 - 2 * p * b2 * a4",
                "e2 = 1.1 * (p * f * a2 - 2 * p * b2 * a4)",
            ),
        ],
        ["tests/test_probes_fluctuation.py"],
    ),
    Mutation(
        "eta4_a4_for_a5",
        "eta4 with (a5 - a4) -> a4 (what the exact point cannot see)",
        [
            (
                "probes/fluctuation.py",
                "e4 = p * f * a3 - 2 * p * b2 * (a5 - a4)",
                "e4 = p * f * a3 - 2 * p * b2 * a4",
            ),
        ],
        ["tests/test_fluctuation_coefficients.py"],
    ),
    Mutation(
        "eta5_10pct",
        "eta5 = eta6 of [LaRagione2024] x 1.1",
        [
            ("probes/fluctuation.py", "e5 = p * f * a3\n", "e5 = 1.1 * p * f * a3\n"),
        ],
        ["tests/test_fluctuation_coefficients.py"],
    ),
    Mutation(
        "beta2_k15",
        "beta2 = -(3/k)(k + 15)/128 instead of (k + 14)",
        [
            ("probes/fluctuation.py", "-3.0 / k * (k + 14) / 128", "-3.0 / k * (k + 15) / 128"),
        ],
        ["tests/test_fluctuation_coefficients.py"],
    ),
    Mutation(
        "w3_weight",
        "weight of a3: s^2 c^2/2 -> 0.45 s^2 c^2",
        [
            (
                "probes/fluctuation.py",
                "lambda s, c: 0.5 * s**2 * c**2 - s**4 / 8,",
                "lambda s, c: 0.45 * s**2 * c**2 - s**4 / 8,",
            ),
        ],
        ["tests/test_fluctuation_coefficients.py"],
    ),
    # ---- issue 26: property-based tests of the contact law, the long run
    Mutation(
        "coulomb_cap_numpy_1.1",
        "Coulomb cap mu F_N -> 1.1 mu F_N (NumPy form)",
        [
            (LAW, "cap = mu * f_n", "cap = 1.1 * mu * f_n"),
        ],
        ["tests/test_contact_law_property.py"],
    ),
    Mutation(
        "lever_arm_R_numba",
        "lever arm R instead of R - h/2 (Numba only)",
        [
            (
                NUMBA,
                "li = ri - 0.5 * h\n        lj = rj - 0.5 * h",
                "li = ri - 0.0 * h\n        lj = rj - 0.0 * h",
            ),
        ],
        ["tests/test_contact_law_property.py"],
    ),
    Mutation(
        "cross_sign_numba",
        "one component of the Numba cross product with a wrong sign",
        [
            (
                NUMBA,
                "return ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx",
                "return ay * bz - az * by, az * bx + ax * bz, ax * by - ay * bx",
            ),
        ],
        ["tests/test_kernel_objectivity.py"],
    ),
    Mutation(
        "dissipation_book_0.9",
        "trapezoidal work of the dissipation book x 0.9 (Numba)",
        [
            (NUMBA, "de[0, c] = -0.5 * ((fox + fx)", "de[0, c] = -0.45 * ((fox + fx)"),
        ],
        ["tests/test_contact_law_property.py"],
    ),
    Mutation(
        "tangential_energy_new",
        "stored tangential energy |S|^2/(2.2 K_T) after the step (Numba)",
        [
            (
                NUMBA,
                "e_new += (sx * sx + sy * sy + sz * sz) / (2.0 * kt) if tang else 0.0",
                "e_new += (sx * sx + sy * sy + sz * sz) / (2.2 * kt) if tang else 0.0",
            ),
        ],
        ["tests/test_contact_law_property.py"],
    ),
    Mutation(
        "skin_criterion_numba",
        "neighbour-list validity 2 max|u| -> 0.2 max|u| (Numba)",
        [
            (
                NUMBA,
                "if 2.0 * math.sqrt(umax2) + emax * reach >= skin:",
                "if 0.2 * math.sqrt(umax2) + emax * reach >= skin:",
            ),
        ],
        ["tests/test_long_run.py"],
    ),
]


def copy_tree(dst: Path) -> None:
    """Copy the repository (tracked and untracked files, no .git, caches, outputs)."""
    ignore = shutil.ignore_patterns(
        ".git", "__pycache__", "*.pyc", ".pytest_cache", "*.egg-info", "results", "*.rrd"
    )
    shutil.copytree(ROOT, dst, ignore=ignore, dirs_exist_ok=True)


def apply(root: Path, m: Mutation) -> str | None:
    """Apply the edits of m under root; returns the first missing snippet, or None."""
    texts = {}
    for f, old, new in m.edits:
        path = root / f
        if not path.exists():
            return f"{f}: file missing"
        s = texts.get(f, path.read_text())
        if s.count(old) != 1:
            return f"{f}: snippet found {s.count(old)} times: {old[:60]!r}"
        texts[f] = s.replace(old, new)
    for f, s in texts.items():
        (root / f).write_text(s)
    return None


def run_one(m: Mutation, timeout: float) -> dict:
    t0 = time.time()
    with tempfile.TemporaryDirectory(prefix="mut_") as tmp:
        root = Path(tmp) / "repo"
        copy_tree(root)
        missing = apply(root, m)
        if missing:
            return dict(name=m.name, status="stale", detail=missing, seconds=0.0)
        env = dict(
            os.environ,
            PYTHONPATH=str(root),
            NUMBA_CACHE_DIR=str(Path(tmp) / "nbcache"),
            OPENMM_GRAN_KERNEL_CACHE=str(Path(tmp) / "kernels"),
            PYTHONDONTWRITEBYTECODE="1",
        )
        cmd = [sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", *m.tests]
        try:
            r = subprocess.run(
                cmd, cwd=root, env=env, capture_output=True, text=True, timeout=timeout
            )
        except subprocess.TimeoutExpired:
            return dict(
                name=m.name, status="timeout", detail=f"> {timeout} s", seconds=time.time() - t0
            )
        last = (r.stdout.strip().splitlines() or [""])[-1]
        failed = [
            ln.split(" ")[1]
            for ln in r.stdout.splitlines()
            if ln.startswith("FAILED") or ln.startswith("ERROR")
        ]
        status = "survived" if r.returncode == 0 else "killed"
        if r.returncode not in (0, 1):  # collection error, crash: still a detection
            status = "killed"
        return dict(
            name=m.name,
            status=status,
            detail=last,
            failed=failed[:5],
            seconds=round(time.time() - t0, 1),
        )


def baseline(timeout: float, tests) -> dict:
    """The unmutated copy must pass the tests, or every mutation would look killed."""
    return run_one(Mutation("baseline", "no edit", [], sorted(set(tests))), timeout)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--only", help="comma-separated mutation names")
    ap.add_argument("--list", action="store_true", help="list the mutations and exit")
    ap.add_argument("--timeout", type=float, default=900.0, help="seconds per mutation")
    ap.add_argument("--json", help="write the results to this file")
    ap.add_argument("--no-baseline", action="store_true")
    a = ap.parse_args(argv)
    muts = MUTATIONS
    if a.only:
        names = a.only.split(",")
        unknown = set(names) - {m.name for m in MUTATIONS}
        if unknown:
            print(f"unknown mutations: {sorted(unknown)}", file=sys.stderr)
            return 2
        muts = [m for m in MUTATIONS if m.name in names]
    if a.list:
        for m in muts:
            print(f"{m.name:28s} {m.description}  [{', '.join(m.tests)}]")
        return 0
    results = []
    if not a.no_baseline:
        b = baseline(a.timeout, [t for m in muts for t in m.tests])
        print(f"baseline: {b['status']} ({b['detail']}, {b['seconds']} s)", flush=True)
        if b["status"] != "survived":
            print("the unmutated tests fail: fix them first", file=sys.stderr)
            return 1
    for m in muts:
        r = run_one(m, a.timeout)
        r["description"] = m.description
        results.append(r)
        print(
            f"{r['status']:9s} {m.name:28s} {r['seconds']:7.1f} s  "
            f"{r.get('failed') or r['detail']}",
            flush=True,
        )
    killed = sum(r["status"] in ("killed", "timeout") for r in results)
    survived = sum(r["status"] == "survived" for r in results)
    stale = sum(r["status"] == "stale" for r in results)
    score = killed / (killed + survived) if killed + survived else float("nan")
    print(f"score: {killed}/{killed + survived} killed = {score:.2f}; stale: {stale}")
    if a.json:
        Path(a.json).write_text(
            json.dumps(
                dict(results=results, killed=killed, survived=survived, stale=stale, score=score),
                indent=1,
            )
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
