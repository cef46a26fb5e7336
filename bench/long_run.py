"""Long run of a frictionless elastic packing: energy, momentum, and the neighbour list.

    nice python bench/long_run.py --steps 1000000 --out DIR [--state data/dense_500.h5]
        [--seed 0] [--agitation 0.5] [--checks 100] [--records 1000] [--skin S]
        [--overwrite]

The packing (default data/dense_500.h5: 500 glass beads, Φ = 0.635, 100 kPa) runs in its
periodic cell at fixed volume with frictionless (tangential "none", μ = 0) undamped
(ζ = 0) Hertz contacts, after random velocities of zero total momentum and kinetic energy
`--agitation` times the elastic energy of the contacts were given to the grains, so that
contacts open and close and the neighbour list is rebuilt (`--skin`, m, default the
engine's 0.1 mean diameter; a small skin makes rebuilds frequent). Nothing dissipates:
the total energy E = kinetic + elastic (Hertz (2/5) k_H h^{5/2}) must be conserved up to the
O(dt²) error of velocity Verlet, which oscillates and must not drift, and the total
momentum Σ m v must stay at its initial value 0 (pairwise forces, exactly opposite).

At `--checks` steps drawn at random (seeded), every pair of grains is tested by brute force
(all N(N-1)/2 pairs, minimum image of the orthorhombic cell; independent of the engine's
cell lists) and the touching pairs are compared with the engine's contacts: a pair that
touches but that the engine does not list is *missed*; a listed contact that does not
touch is *spurious*; the overlaps of the common pairs are compared too.

Writes DIR/long_run.json (parameters, the summary, the time series) and DIR/long_run.svg
and DIR/long_run.pdf (relative energy error and momentum against steps, the missed-contact
count); prints the summary. An existing DIR/long_run.json is not replaced without
--overwrite. docs/VALIDATION.md gives the figures of a 1e6-step run.
"""

from __future__ import annotations

import argparse
import json
import os
import platform as _platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

DEFAULT_STATE = ROOT / "data" / "dense_500.h5"
OUTPUTS = ("long_run.json", "long_run.svg", "long_run.pdf")


def brute_force_contacts(x, radius, lengths):
    """Touching pairs by an all-pairs search: {(i, j): overlap} for i < j, with the
    minimum image of the orthorhombic cell (valid while 2 R_max < L/2)."""
    n = len(x)
    i, j = np.triu_indices(n, 1)
    dx = x[j] - x[i]
    dx -= lengths * np.round(dx / lengths)
    d = np.sqrt(np.einsum("ij,ij->i", dx, dx))
    h = radius[i] + radius[j] - d
    t = h > 0
    return {(int(a), int(b)): float(o) for a, b, o in zip(i[t], j[t], h[t])}


def compare_contacts(brute: dict, engine: dict) -> dict:
    """Missed (touching, not listed), spurious (listed, not touching) pairs, and the
    largest overlap difference of the common pairs (m)."""
    missed = sorted(set(brute) - set(engine))
    spurious = sorted(set(engine) - set(brute))
    common = set(brute) & set(engine)
    dh = max((abs(brute[k] - engine[k]) for k in common), default=0.0)
    return dict(
        missed=len(missed),
        spurious=len(spurious),
        common=len(common),
        max_overlap_difference=dh,
        missed_pairs=missed[:10],
        spurious_pairs=spurious[:10],
    )


def engine_contacts(sim) -> dict:
    c = sim.contacts()
    return {
        (int(min(a, b)), int(max(a, b))): float(h)
        for (a, b), h in zip(c.pairs.tolist(), c.overlap.tolist())
        if h > 0
    }


def prepare(state_path, seed: int, agitation: float):
    """The frictionless undamped packing, agitated (zero momentum, KE = agitation x
    elastic energy)."""
    from openmm_gran.engine.simulation import Simulation
    from openmm_gran.files.state_file import load_state
    from openmm_gran.state.state import ContactModel, Contacts

    s = load_state(state_path)
    if s.dimension != 3:
        raise ValueError(f"{state_path}: a 3D state is needed, got dimension {s.dimension}")
    s.contact_model = ContactModel(friction=0.0, damping_ratio=0.0, tangential="none")
    s.contacts = Contacts()
    s.extras = {}
    probe = Simulation(s, platform="Numba")
    e_el = probe.elastic_energy()
    if not e_el > 0:
        raise ValueError(f"{state_path}: the packing has no contact (elastic energy 0)")
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(s.n, 3))
    m = s.mass
    v -= (m[:, None] * v).sum(0) / m.sum()
    ke = 0.5 * float(np.sum(m * np.einsum("ij,ij->i", v, v)))
    s.velocity = v * np.sqrt(agitation * e_el / ke)
    s.angular_velocity = np.zeros((s.n, 3))
    return s


def _record(series, sim, stop, steps, record_every, e0, p_scale, energy, momentum) -> None:
    """Append the measures of the run at stop to series, at each record step and the last."""
    if stop % record_every == 0 or stop == steps:
        series["step"].append(stop)
        series["relative_energy_error"].append((energy() - e0) / e0)
        series["momentum"].append(float(np.linalg.norm(momentum())) / p_scale)
        series["contacts"].append(len(sim.contacts()))
        series["kinetic_fraction"].append(sim.kinetic_energy() / e0)
        series["dissipated"].append(
            sim.dissipated_energy / e0 if sim.backend.tracks_energy else float("nan")
        )


def _check(sim, stop, check_steps, check_rows) -> None:
    """At a check step, append the comparison of the engine contacts with brute force."""
    if stop in check_steps:
        d = sim.backend.pull()
        row = compare_contacts(
            brute_force_contacts(d.x, sim.static.radius, d.lengths), engine_contacts(sim)
        )
        row["step"] = stop
        check_rows.append(row)


def run(
    state_path=DEFAULT_STATE,
    steps: int = 1_000_000,
    seed: int = 0,
    agitation: float = 0.5,
    checks: int = 100,
    records: int = 1000,
    platform: str = "Numba",
    skin: float | None = None,
    progress: bool = False,
) -> dict:
    from openmm_gran.engine.simulation import Simulation

    s = prepare(state_path, seed, agitation)
    sim = Simulation(s, platform=platform, skin=skin)
    sim.backend.advance(0, [0.0, 0.0, 0.0])  # compile the kernel before the clock starts
    m = sim.static.mass[:, None]

    def energy():
        return sim.kinetic_energy() + sim.elastic_energy()

    def momentum():
        return (m * sim.velocities()).sum(0)

    e0 = energy()
    p_scale = float(np.sum(m[:, 0] * np.linalg.norm(sim.velocities(), axis=1)))
    record_every = max(1, steps // max(1, records))
    rng = np.random.default_rng(seed + 1)
    check_steps = set(rng.integers(1, steps + 1, size=min(checks, steps)).tolist())
    stops = sorted(set(range(record_every, steps + 1, record_every)) | check_steps | {steps})
    series = dict(
        step=[0],
        relative_energy_error=[0.0],
        momentum=[0.0],
        contacts=[],
        kinetic_fraction=[sim.kinetic_energy() / e0],
        dissipated=[0.0],
    )
    series["contacts"].append(len(sim.contacts()))
    check_rows = []
    t0 = time.perf_counter()
    done = 0
    bar = None
    if progress:
        from openmm_gran.reporters import progress_bar

        bar = progress_bar(steps, desc="long run", mininterval=1.0)
    for stop in stops:
        sim.run(stop - done)
        if bar is not None:
            bar.update(stop - done)
        done = stop
        _check(sim, stop, check_steps, check_rows)
        _record(series, sim, stop, steps, record_every, e0, p_scale, energy, momentum)
    wall = time.perf_counter() - t0
    if bar is not None:
        bar.close()
    summary = _summary(series, check_rows, steps, s, sim, e0, wall)
    return dict(
        summary=summary,
        series=series,
        checks=check_rows,
        parameters=dict(
            state=_shown(state_path),
            steps=steps,
            seed=seed,
            agitation=agitation,
            checks=checks,
            records=records,
            platform=platform,
            skin=sim.static.skin,
            threads=os.environ.get("OPENMM_GRAN_THREADS", "1"),
            machine=_platform.machine(),
            python=_platform.python_version(),
        ),
    )


def _summary(series: dict, check_rows: list, steps: int, s, sim, e0: float, wall: float) -> dict:
    """The summary of a long run: energy error and drift, momentum, the contact checks."""
    err = np.array(series["relative_energy_error"])
    st = np.array(series["step"], float)
    half = len(err) // 2
    summary = dict(
        steps=steps,
        grains=int(s.n),
        dt=sim.dt,
        simulated_time=steps * sim.dt,
        initial_energy=e0,
        initial_kinetic_fraction=series["kinetic_fraction"][0],
        max_abs_relative_energy_error=float(np.max(np.abs(err))),
        final_relative_energy_error=float(err[-1]),
        # drift: the mean error of the second half minus that of the first half
        energy_drift_between_halves=float(np.mean(err[half:]) - np.mean(err[1:half]))
        if half > 1
        else float("nan"),
        energy_error_slope_per_million_steps=float(np.polyfit(st, err, 1)[0] * 1e6)
        if len(st) > 2
        else float("nan"),
        max_relative_momentum=float(np.max(series["momentum"])),
        final_dissipated_fraction=float(series["dissipated"][-1]),
        checks=len(check_rows),
        missed_contacts=int(sum(r["missed"] for r in check_rows)),
        spurious_contacts=int(sum(r["spurious"] for r in check_rows)),
        contacts_checked=int(sum(r["common"] for r in check_rows)),
        max_overlap_difference=float(
            max((r["max_overlap_difference"] for r in check_rows), default=0.0)
        ),
        contacts_min=int(min(series["contacts"])),
        contacts_max=int(max(series["contacts"])),
        rebuilds=int(sim.rebuilds),
        wall_seconds=wall,
        steps_per_second=steps / wall,
        platform=sim.platform,
    )
    return summary


def _shown(path) -> str:
    """A path as written in the outputs: relative to the repository when inside it."""
    p = Path(path).resolve()
    try:
        return str(p.relative_to(ROOT))
    except ValueError:
        return str(path)


def figure(result: dict, out_dir: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sr, sm = result["series"], result["summary"]
    steps = np.array(sr["step"])
    fig, (a, b) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    a.plot(steps, sr["relative_energy_error"], lw=0.8)
    a.axhline(0, color="0.6", lw=0.5)
    a.set_ylabel("relative energy error (E - E0)/E0 (-)")
    a.set_title(
        f"{sm['grains']} frictionless elastic spheres, fixed cell, dt = "
        f"{sm['dt']:.3g} s, {sm['rebuilds']} list rebuilds\nmissed contacts: "
        f"{sm['missed_contacts']} in {sm['checks']} brute-force checks "
        f"({sm['contacts_checked']} contacts)",
        fontsize=9,
    )
    b.plot(steps, sr["momentum"], lw=0.8, color="C1")
    b.set_ylabel("|Σ m v| / Σ m|v0| (-)")
    b.set_xlabel("steps")
    fig.tight_layout()
    paths = [out_dir / "long_run.svg", out_dir / "long_run.pdf"]
    for p in paths:
        fig.savefig(p)
    plt.close(fig)
    return paths


def build_parser() -> argparse.ArgumentParser:
    """The command line of the long run."""
    ap = argparse.ArgumentParser(
        prog="python bench/long_run.py", description=__doc__.split("\n")[0]
    )
    ap.add_argument("--steps", type=int, default=1_000_000, help="number of steps")
    ap.add_argument("--out", required=True, help="output folder (created if missing)")
    ap.add_argument(
        "--state",
        default=str(DEFAULT_STATE),
        help="3D state file (default: the repository's data/dense_500.h5)",
    )
    ap.add_argument("--seed", type=int, default=0, help="seed of the velocities and checks")
    ap.add_argument(
        "--agitation",
        type=float,
        default=0.5,
        help="initial kinetic energy / elastic energy of the contacts (-)",
    )
    ap.add_argument(
        "--checks",
        type=int,
        default=100,
        help="number of brute-force contact checks at random steps",
    )
    ap.add_argument(
        "--records",
        type=int,
        default=1000,
        help="number of points of the energy and momentum series",
    )
    ap.add_argument("--platform", default="Numba", help="engine platform (default Numba)")
    ap.add_argument(
        "--skin",
        type=float,
        default=None,
        help="neighbour-list skin (m; default: the engine's, 0.1 mean diameter)",
    )
    ap.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    ap.add_argument("--progress", action="store_true", help="show a progress bar")
    ap.add_argument(
        "--replot",
        action="store_true",
        help="only redraw the figures of DIR/long_run.json (with --overwrite)",
    )
    return ap


def main(argv=None) -> int:
    ap = build_parser()
    a = ap.parse_args(argv)
    err = None
    if a.steps < 1:
        err = f"--steps must be >= 1, got {a.steps}"
    elif not a.agitation > 0:
        err = f"--agitation must be > 0, got {a.agitation}"
    elif a.checks < 0 or a.records < 1:
        err = f"--checks must be >= 0 and --records >= 1, got {a.checks}, {a.records}"
    elif a.skin is not None and not a.skin > 0:
        err = f"--skin must be > 0 m, got {a.skin}"
    elif not Path(a.state).is_file():
        err = f"--state {a.state}: no such file"
    out = Path(a.out)
    if err is None and out.exists() and not out.is_dir():
        err = f"--out {out} exists and is not a folder"
    if err is None and a.replot:
        if not (out / "long_run.json").is_file():
            err = f"--replot: {out / 'long_run.json'}: no such file"
        elif not a.overwrite:
            err = "--replot replaces the figures: add --overwrite"
        else:
            figure(json.loads((out / "long_run.json").read_text()), out)
            return 0
    if err is None and not a.overwrite:
        there = [n for n in OUTPUTS if (out / n).exists()]
        if there:
            err = f"{out / there[0]} exists: use --overwrite to replace it"
    if err:
        print(f"long_run: error: {err}", file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    try:
        res = run(
            a.state,
            a.steps,
            a.seed,
            a.agitation,
            a.checks,
            a.records,
            a.platform,
            skin=a.skin,
            progress=a.progress,
        )
    except (ValueError, OSError) as exc:
        print(f"long_run: error: {exc}", file=sys.stderr)
        return 2
    res["command"] = "python bench/long_run.py " + " ".join(
        argv if argv is not None else sys.argv[1:]
    )
    (out / "long_run.json").write_text(json.dumps(res, indent=1))
    figure(res, out)
    sm = res["summary"]
    print(
        f"{sm['steps']} steps of {sm['grains']} grains ({sm['platform']}, "
        f"{sm['steps_per_second']:.0f} steps/s, {sm['rebuilds']} list rebuilds): "
        f"max |dE/E0| = {sm['max_abs_relative_energy_error']:.3g}, final dE/E0 = "
        f"{sm['final_relative_energy_error']:.3g}, drift between halves = "
        f"{sm['energy_drift_between_halves']:.3g}; max |P|/P0 = "
        f"{sm['max_relative_momentum']:.3g}; contacts: {sm['missed_contacts']} missed, "
        f"{sm['spurious_contacts']} spurious in {sm['checks']} checks "
        f"({sm['contacts_checked']} contacts compared)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
