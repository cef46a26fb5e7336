"""openmm-gran beside LAMMPS, step by step, with rolling and twisting resistance.

    python bench/lammps_rolling.py --lammps PATH/TO/lmp [--steps 2000] [--every 100]
        [--seed 1] [--undamped] [--rolling-damping G] [--out bench/results/lammps_rolling.json]
        [--overwrite]
    python bench/lammps_rolling.py --lammps PATH/TO/lmp
        --pair-reference data/lammps_rolled_pair.json

The results in bench/results/: lammps_rolling.json (--steps 2000 --every 10),
lammps_rolling_undamped.json (+ --undamped), lammps_rolling_undamped_no_dashpot.json
(+ --undamped --rolling-damping 0).

An agitated dense packing (data/dense_500.h5, glass beads at 100 kPa; every grain given a
random velocity and spin, seed ``--seed``) is run for ``--steps`` steps of the same time step
in openmm-gran (Numba, one thread) and in LAMMPS (`pair granular`, bench/lammps/in.rolling.lmp)
twice: with the tangential law alone (rolling and twisting none: the baseline, how closely
the two codes agree on Hertz-Mindlin) and with `rolling sds k_roll gamma_roll mu_roll
twisting marshall` (contact_model rolling "sds", twisting "marshall"). At every ``--every``
steps it reports the largest position difference (in grain radii), and the rms velocity and
spin differences relative to their rms values: the same growth in both cases means the
rolling and twisting resistance adds no disagreement of its own. Prints and writes JSON.

LAMMPS: `pip install 'lammps[mpi]==2025.7.22.4.0'` in a virtual environment; the binary is
site-packages/lammps/lmp, run with LD_LIBRARY_PATH=<venv>/lib (bench/lammps/README.md).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))

#: the rolling/twisting parameters of the comparison (SI): k_roll N/m, gamma_roll N s/m, mu_roll
ROLL = dict(
    rolling="sds",
    rolling_stiffness=1e6,
    rolling_damping=0.1,
    rolling_friction=0.1,
    twisting="marshall",
)
#: LAMMPS coeff_restitution equal to the damping ratio 0.5 of data/dense_500.h5
ECOEF = 0.12788099647664924


def agitated_state(seed: int, speed: float):
    """data/dense_500.h5 with random velocities (rms ``speed`` m/s per component) and spins
    (rms speed/R rad/s)."""
    from openmm_gran.files.state_file import load_state

    s = load_state(ROOT / "data" / "dense_500.h5")
    rng = np.random.default_rng(seed)
    s.velocity = rng.normal(0.0, speed, (s.n, 3))
    s.angular_velocity = rng.normal(0.0, speed / float(s.radius.mean()), (s.n, 3))
    return s


def run_ours(state, model, dt: float, steps: int, every: int) -> list:
    """[(x, v, w)] at steps 0, every, 2 every ... (Numba, one thread)."""
    from openmm_gran.engine.simulation import Simulation

    s = dataclasses.replace(state, contact_model=model)
    sim = Simulation(s, platform="Numba", dt=dt, chunk=every)
    out = [(sim.positions(), sim.velocities(), sim.angular_velocities())]
    for _ in range(steps // every):
        sim.run(every)
        out.append((sim.positions(), sim.velocities(), sim.angular_velocities()))
    return out


def run_lammps(
    lmp: Path,
    data: Path,
    extra: str,
    dt: float,
    steps: int,
    every: int,
    work: Path,
    ecoef: float = ECOEF,
) -> list:
    """[(x, v, w)] of LAMMPS at the same steps (dump of bench/lammps/in.rolling.lmp)."""
    env = lammps_env(lmp)
    dump = work / f"dump_{abs(hash(extra))}.txt"
    cmd = [
        str(lmp),
        "-log",
        "none",
        "-screen",
        "none",
        "-in",
        str(HERE / "lammps" / "in.rolling.lmp"),
        "-var",
        "data",
        str(data),
        "-var",
        "dt",
        repr(dt),
        "-var",
        "ecoef",
        repr(ecoef),
        "-var",
        "nsteps",
        str(steps),
        "-var",
        "every",
        str(every),
        "-var",
        "dump",
        str(dump),
        "-var",
        "extra",
        extra,
    ]
    p = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=work, timeout=3600)
    if p.returncode != 0:
        raise RuntimeError(f"LAMMPS failed (exit {p.returncode}): {(p.stdout + p.stderr)[-800:]}")
    return read_dump(dump)


def lammps_env(lmp: Path) -> dict:
    """The environment of a LAMMPS run: one OpenMP thread, the libraries of its venv."""
    env = dict(os.environ, OMP_NUM_THREADS="1")
    libdir = lmp.resolve().parents[3] if "site-packages" in str(lmp) else lmp.parent
    env["LD_LIBRARY_PATH"] = (
        f"{libdir}:{lmp.parent.parent / 'lib'}:{env.get('LD_LIBRARY_PATH', '')}"
    )
    return env


def lammps_version(lmp: Path) -> str:
    """The version line of ``lmp -h`` (recorded instead of the path of the executable)."""
    p = subprocess.run([str(lmp), "-h"], capture_output=True, text=True, env=lammps_env(lmp))
    line = next((ln for ln in p.stdout.splitlines() if "Simulator" in ln), "LAMMPS")
    return line.split(" - ", 1)[-1].strip()


def read_dump(path: Path) -> list:
    frames, lines = [], path.read_text().splitlines()
    k = 0
    while k < len(lines):
        if lines[k].startswith("ITEM: NUMBER OF ATOMS"):
            n = int(lines[k + 1])
            k += 2
            while not lines[k].startswith("ITEM: ATOMS"):
                k += 1
            a = np.array([[float(v) for v in ln.split()] for ln in lines[k + 1 : k + 1 + n]])
            a = a[np.argsort(a[:, 0])]
            frames.append((a[:, 1:4], a[:, 4:7], a[:, 7:10]))
            k += 1 + n
        else:
            k += 1
    return frames


def differences(ours: list, theirs: list, lengths, radius: float, every: int) -> list:
    rows = []
    for k, ((x, v, w), (xl, vl, wl)) in enumerate(zip(ours, theirs)):
        dx = x - xl
        dx -= np.rint(dx / lengths) * lengths  # nearest image
        rms = lambda a: float(np.sqrt(np.mean(np.sum(a * a, axis=1))))  # noqa: E731
        rows.append(
            {
                "step": k * every,
                "max_dx_over_R": float(np.abs(dx).max() / radius),
                "rms_dv_rel": rms(v - vl) / rms(vl),
                "rms_dw_rel": rms(w - wl) / rms(wl),
            }
        )
    return rows


def pair_reference(lmp: Path, out: Path, nsteps: int = 300) -> dict:
    """The torques and spins of LAMMPS on the rolled and twisted pair of
    tests/test_rolling.py (spins +-(3, -2, 10) rad/s, overlap 1e-6 m, beads of radius
    5e-4 m and density 1e15 kg/m^3, rolling sds 4e5 0 0.05, twisting marshall, dt 1e-7 s)
    at every step: the small stored reference that the suite compares with."""
    from openmm_gran.files.exchange import export
    from openmm_gran.files.state_file import save_state
    from openmm_gran.state.state import ContactModel, Materials, State

    R, h, box = 5e-4, 1e-6, 1e-2
    c = box / 2
    w0 = np.array([3.0, -2.0, 10.0])
    s = State(
        radius=np.array([R, R]),
        position=np.array([[c - R + h / 2, c, c], [c + R - h / 2, c, c]]),
        cell=np.diag([box] * 3),
        materials=Materials(np.array([70e9]), np.array([0.3]), np.array([1e15])),
        angular_velocity=np.array([w0, -w0]),
        contact_model=ContactModel(0.3, 0.0),
    )
    extra = "rolling sds 400000.0 0.0 0.05 twisting marshall"
    env = lammps_env(lmp)
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        save_state(s, work / "p.h5")
        export(work / "p.h5", "lammps-data", work / "p.data")
        cmd = [
            str(lmp),
            "-log",
            "none",
            "-screen",
            "none",
            "-in",
            str(HERE / "lammps" / "in.rolled_pair.lmp"),
            "-var",
            "data",
            "p.data",
            "-var",
            "dt",
            "1e-07",
            "-var",
            "nsteps",
            str(nsteps),
            "-var",
            "dump",
            "d.txt",
            "-var",
            "extra",
            extra,
        ]
        p = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=work)
        if p.returncode != 0:
            raise RuntimeError(f"LAMMPS failed: {(p.stdout + p.stderr)[-800:]}")
        frames = read_dump(work / "d.txt")
    ref = {
        "what": pair_reference.__doc__.split("\n\n")[0].strip(),
        "lammps": lammps_version(lmp),
        "input": "bench/lammps/in.rolled_pair.lmp",
        "pair_coeff_extra": extra,
        "dt_s": 1e-7,
        "torque_0": [f[0][0].tolist() for f in frames],
        "omega_0": [f[1][0].tolist() for f in frames],
    }
    out.write_text(json.dumps(ref) + "\n")
    return ref


def build_parser() -> argparse.ArgumentParser:
    """The command line of the benchmark."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--lammps", required=True, type=Path, help="the LAMMPS executable (lmp)")
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--every", type=int, default=100)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument(
        "--speed",
        type=float,
        default=0.01,
        help="rms agitation velocity per component (m/s; spins speed/R)",
    )
    p.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "lammps_rolling.json")
    p.add_argument(
        "--rolling-damping", type=float, default=ROLL["rolling_damping"], help="gamma_roll (N s/m)"
    )
    p.add_argument(
        "--undamped",
        action="store_true",
        help="normal damping 0 in both codes (LAMMPS coeff_restitution 1)",
    )
    p.add_argument(
        "--pair-reference",
        type=Path,
        default=None,
        help="only write the stored LAMMPS reference of the rolled pair "
        "(data/lammps_rolled_pair.json) and stop",
    )
    p.add_argument("--overwrite", action="store_true", help="replace an existing output")
    return p


def main(argv=None) -> int:
    p = build_parser()
    a = p.parse_args(argv)
    target = a.pair_reference if a.pair_reference is not None else a.out
    if target.exists() and not a.overwrite:
        p.error(f"{target}: exists; refusing to replace it (pass --overwrite)")
    if a.pair_reference is not None:
        pair_reference(a.lammps, a.pair_reference)
        return 0
    from openmm_gran.engine.simulation import default_dt
    from openmm_gran.files.exchange import export
    from openmm_gran.files.state_file import save_state

    state = agitated_state(a.seed, a.speed)
    dt = default_dt(state)
    lengths = np.diag(state.cell)
    base = dataclasses.replace(
        state.contact_model, **({"damping_ratio": 0.0} if a.undamped else {})
    )
    ecoef = 1.0 if a.undamped else ECOEF
    roll = dict(ROLL, rolling_damping=a.rolling_damping)
    cases = {
        "tangential only": (base, "rolling none twisting none"),
        "rolling sds + twisting marshall": (
            dataclasses.replace(base, **roll),
            "rolling sds {rolling_stiffness!r} {rolling_damping!r} {rolling_friction!r} "
            "twisting marshall".format(**roll),
        ),
    }
    result = {
        "state": "data/dense_500.h5 agitated",
        "seed": a.seed,
        "speed_m_s": a.speed,
        "damping_ratio": base.damping_ratio,
        "lammps_coeff_restitution": ecoef,
        "dt_s": dt,
        "steps": a.steps,
        "lammps": lammps_version(a.lammps),
        "parameters": roll,
        "cases": {},
    }
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        save_state(state, work / "s.h5")
        export(work / "s.h5", "lammps-data", work / "s.data")
        runs = {}
        for name, (model, extra) in cases.items():
            ours = runs[name] = run_ours(state, model, dt, a.steps, a.every)
            theirs = run_lammps(a.lammps, work / "s.data", extra, dt, a.steps, a.every, work, ecoef)
            result["cases"][name] = {
                "lammps_keywords": extra,
                "rows": differences(ours, theirs, lengths, float(state.radius.mean()), a.every),
            }
    # the size of what is compared: openmm-gran with against without the resistance
    result["effect_of_rolling_and_twisting (openmm-gran, with vs without)"] = differences(
        *runs.values(), lengths, float(state.radius.mean()), a.every
    )
    text = json.dumps(result, indent=1)
    print(text)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
