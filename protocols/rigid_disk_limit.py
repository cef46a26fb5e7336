"""The frictionless rigid-disk limit of [Roux-lectures-2] ("The special case of rigid,
frictionless grains (disks)"): isostatic packings and the deviator intervals between
rearrangements, against the number of disks.

    python -m protocols.rigid_disk_limit --sizes 50,100,200 --out DIR [--seeds 2]
        [--kappa 1e5] [--stress-ratio-step 0.002] [--max-stress-ratio 0.3]
        [--inertial-number 1e-3] [--platform NAME] [--overwrite]

For each size N and seed: a frictionless disk packing is assembled (protocols.assemble,
``--dimension 2 --recipe A --friction 0``) at stiffness number κ (large: the rigid limit is
κ -> inf), its backbone coordination z* measured (isostatic: z* -> 4 as κ -> inf, with the
finite-N value 4 - 2/N' of a periodic backbone of N' disks). Then a stress-controlled biaxial
test at constant mean stress p = (σ1 + σ2)/2: q/p = (σ2 - σ1)/p raised by
``--stress-ratio-step`` and the sample equilibrated at each step (all axes stress
controlled, the criteria of the engine). A *rearrangement* is an equilibrium whose backbone
contact list (pairs and images, rattlers removed) differs from the previous one: a rigid
frictionless packing is isostatic, so it cannot change its contact network without losing
its equilibrium; between two rearrangements the configuration stays in equilibrium over an
interval dq of q/p, the *stability range* of [Roux-lectures-2], which shrinks as N grows. The
intervals are measured to the resolution of the step (each is a multiple of it). The run of
one sample stops at ``--max-stress-ratio`` or when no equilibrium is found.

Outputs: DIR/samples.csv (one row per sample: N, seed, κ, Φ, z, z*, x0, the number of
stress steps, rearrangements, mean and median dq, max q/p reached), DIR/steps.csv (one row
per stress step: N, seed, q/p, z*, contacts changed, rearrangement flag), DIR/sizes.csv
(per N: mean z* and its standard deviation over seeds, mean dq and its standard error over
all intervals, the fitted exponent of dq ~ N^-a), DIR/rigid_disk_limit.png (z* and dq
against N), and the assembled states DIR/state-N<N>-s<seed>.h5.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from . import common
from .common import ProtocolError, Tolerances

if TYPE_CHECKING:  # the annotations only
    from collections.abc import Callable, Iterable

    from openmm_gran.state.state import State

SAMPLE_COLUMNS = [
    "n",
    "seed",
    "kappa",
    "phi",
    "z",
    "z_star",
    "x0",
    "stress_steps",
    "rearrangements",
    "mean_dq",
    "median_dq",
    "max_q_over_p",
]
STEP_COLUMNS = [
    "n",
    "seed",
    "q_over_p",
    "z_star",
    "contacts_changed",
    "rearrangement",
    "equilibrated",
    "md_steps",
]
SIZE_COLUMNS = [
    "n",
    "samples",
    "z_star_mean",
    "z_star_std",
    "intervals",
    "dq_mean",
    "dq_sem",
    "exponent",
]


def _backbone_keys(sim) -> np.ndarray:
    from openmm_gran.analysis.measures import backbone
    from openmm_gran.analysis.network import pair_keys

    c = sim.contacts()
    n = len(sim.static.radius)
    _, bb = backbone(c.pairs, n, True, dimension=2)
    return np.sort(pair_keys(c.pairs[bb, 0], c.pairs[bb, 1], c.image[bb], n))


def stability_ranges(
    state: State,
    *,
    step: float = 0.002,
    max_stress_ratio: float = 0.3,
    platform: str = "auto",
    tol: Tolerances | None = None,
    max_steps: int = 5_000_000,
    inertial_number: float = 1e-3,
    log: Callable[[str], None] | None = None,
) -> list:
    """The stress-controlled biaxial test of a frictionless 2D ``state`` (module doc), q/p
    (-) raised by ``step`` up to ``max_stress_ratio`` at constant p (N/m, compression
    positive): rows of STEP_COLUMNS[2:] (q/p, z*, contacts changed, rearrangement, equilibrated,
    MD steps)."""
    from openmm_gran.analysis.measures import coordination_measures
    from openmm_gran.engine.cell import Loading

    if int(state.dimension) != 2 or not state.contact_model.law().frictionless:
        raise ProtocolError("the rigid-disk limit is for frictionless 2D states")
    tol = tol or Tolerances()
    log = log or (lambda s: None)
    sim = common.make_sim(state, platform, Loading.fixed(2))
    p = float(sim.pressure())
    if not p > 0:
        raise ProtocolError("the state carries no stress (p <= 0)")
    prev = _backbone_keys(sim)
    rows = []
    k = 0
    while True:
        k += 1
        r = k * float(step)
        if r > max_stress_ratio + 1e-12:
            break
        q = r * p
        sim.set_loading(
            Loading.mixed([("stress", p - q / 2), ("stress", p + q / 2)], inertial_number)
        )
        rep, n = common.equilibrate(sim, tol, max_steps)
        now = _backbone_keys(sim)
        changed = int(len(np.setxor1d(prev, now, assume_unique=True)))
        c = sim.contacts()
        cm = coordination_measures(c.pairs, len(sim.static.radius), True, dimension=2)
        rows.append([r, cm["z_star"], changed, int(changed > 0), int(rep.ok), n])
        prev = now
        if not rep.ok:
            log(f"q/p = {r:.4f}: no equilibrium within {max_steps} steps; stopping")
            break
    return rows


def intervals(rows: list[list]) -> np.ndarray:
    """Deviator intervals dq (of q/p) between successive rearrangements (module doc):
    the differences of q/p between equilibrated rearrangement steps, the start counted as
    one (the loading leaves the assembled equilibrium there)."""
    r = np.asarray([row[0] for row in rows if row[4]], float)
    flag = np.asarray([row[3] for row in rows if row[4]], bool)
    marks = np.concatenate([[0.0], r[flag]])
    return np.diff(marks)


def _size_rows(by_n) -> list:
    """One row per size: samples, z* mean and std, the stability intervals and the size exponent."""
    size_rows = []
    ns = sorted(by_n)
    means = [np.mean(by_n[n]["dq"]) if by_n[n]["dq"] else math.nan for n in ns]
    ok = [i for i, v in enumerate(means) if np.isfinite(v) and v > 0]
    expo = math.nan
    if len(ok) >= 2:
        expo = float(-np.polyfit(np.log([ns[i] for i in ok]), np.log([means[i] for i in ok]), 1)[0])
    for n, mdq in zip(ns, means):
        dq = np.asarray(by_n[n]["dq"])
        size_rows.append(
            [
                n,
                len(by_n[n]["z"]),
                float(np.mean(by_n[n]["z"])),
                float(np.std(by_n[n]["z"])),
                len(dq),
                mdq,
                float(dq.std(ddof=1) / math.sqrt(len(dq))) if len(dq) > 1 else math.nan,
                expo,
            ]
        )
    return size_rows


def run(
    sizes: Iterable[int],
    seeds: int = 2,
    kappa: float = 1e5,
    *,
    step: float = 0.002,
    max_stress_ratio: float = 0.3,
    inertial_number: float = 1e-3,
    platform: str = "auto",
    tol: Tolerances | None = None,
    out: Path | None = None,
    log: Callable[[str], None] | None = None,
) -> dict:
    """The study of the module doc: ``seeds`` frictionless disk packings of each of the
    ``sizes`` (disks) at the stiffness number ``kappa`` (-), each through
    :func:`stability_ranges` (``step`` and ``max_stress_ratio`` of q/p, -); the assembled
    states saved in ``out`` when given. Returns dict(samples, steps, sizes) of rows."""
    from openmm_gran.files.state_file import save_state

    from .assemble import NORMAL_STIFFNESS_2D, POLYDISPERSITY_2D, assemble

    log = log or (lambda s: None)
    samples, steps, by_n = [], [], {}
    for n in sizes:
        for seed in range(int(seeds)):
            st, m = assemble(
                "A",
                int(n),
                NORMAL_STIFFNESS_2D / float(kappa),
                seed=seed,
                platform=platform,
                inertial_number=inertial_number,
                friction=0.0,
                dimension=2,
                tol=tol,
                polydispersity=POLYDISPERSITY_2D,
                density=1.0,
            )
            if out is not None:
                save_state(st, out / f"state-N{n}-s{seed}.h5", overwrite=True)
            log(f"N = {n}, seed {seed}: Φ = {m['phi']:.4f}, z* = {m['z_star']:.4f}")
            rows = stability_ranges(
                st,
                step=step,
                max_stress_ratio=max_stress_ratio,
                platform=platform,
                tol=tol,
                inertial_number=inertial_number,
                log=log,
            )
            dq = intervals(rows)
            steps += [[n, seed] + r for r in rows]
            samples.append(
                [
                    n,
                    seed,
                    m["kappa"],
                    m["phi"],
                    m["z"],
                    m["z_star"],
                    m["x0"],
                    len(rows),
                    int(sum(r[3] for r in rows if r[4])),
                    float(dq.mean()) if len(dq) else math.nan,
                    float(np.median(dq)) if len(dq) else math.nan,
                    max([r[0] for r in rows if r[4]], default=0.0),
                ]
            )
            d = by_n.setdefault(int(n), {"z": [], "dq": []})
            d["z"].append(m["z_star"])
            d["dq"] += dq.tolist()
    size_rows = _size_rows(by_n)
    return dict(samples=samples, steps=steps, sizes=size_rows)


def figure(res: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = np.asarray(res["sizes"], float)
    fig, ax = plt.subplots(1, 2, figsize=(8.5, 3.5))
    ax[0].errorbar(s[:, 0], s[:, 2], yerr=s[:, 3], fmt="o-")
    ax[0].axhline(4.0, color="k", lw=0.8, ls="--")
    ax[0].set(xscale="log", xlabel="N", ylabel="z*", title="frictionless disks: z* -> 4")
    ax[1].errorbar(s[:, 0], s[:, 5], yerr=s[:, 6], fmt="o-")
    ax[1].set(
        xscale="log",
        yscale="log",
        xlabel="N",
        ylabel="dq (of q/p)",
        title=f"stability range (exponent {s[0, 7]:.2f})",
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m protocols.rigid_disk_limit",
        description="Frictionless rigid-disk limit: z* and the "
        "deviator intervals between rearrangements "
        "against N (module doc).",
    )
    p.add_argument("--sizes", required=True, help="comma-separated numbers of disks")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--seeds", type=int, default=2, help="samples per size (default 2)")
    p.add_argument("--kappa", type=float, default=1e5, help="stiffness number (default 1e5)")
    p.add_argument(
        "--stress-ratio-step",
        type=float,
        default=0.002,
        help="step of q/p (default 0.002): the resolution of dq",
    )
    p.add_argument("--max-stress-ratio", type=float, default=0.3, help="largest q/p (default 0.3)")
    p.add_argument(
        "--inertial-number",
        type=float,
        default=1e-3,
        help="bound of the strain rates (default 1e-3)",
    )
    p.add_argument("--platform", default="auto", help="engine platform (default auto)")
    p.add_argument("--stress-tol", type=float, default=1e-3)
    p.add_argument("--force-tol", type=float, default=1e-3)
    p.add_argument("--kinetic-tol", type=float, default=1e-6)
    p.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    return p


def _main(args) -> int:
    try:
        sizes = [int(v) for v in args.sizes.split(",")]
    except ValueError:
        raise ProtocolError(f"--sizes: comma-separated integers, got {args.sizes!r}") from None
    if any(n < 4 for n in sizes):
        raise ProtocolError(f"--sizes must be >= 4 disks, got {sizes}")
    for name in ("kappa", "stress_ratio_step", "max_stress_ratio", "inertial_number"):
        common.positive("--" + name.replace("_", "-"), getattr(args, name))
    out = Path(args.out)
    if out.exists() and any(out.iterdir()) and not args.overwrite:
        raise ProtocolError(f"{out} exists and is not empty (give --overwrite)")
    out.mkdir(parents=True, exist_ok=True)
    tol = Tolerances(args.stress_tol, args.force_tol, args.kinetic_tol)
    res = run(
        sizes,
        args.seeds,
        args.kappa,
        step=args.stress_ratio_step,
        max_stress_ratio=args.max_stress_ratio,
        inertial_number=args.inertial_number,
        platform=args.platform,
        tol=tol,
        out=out,
        log=lambda s: print(s, file=sys.stderr),
    )
    common.write_csv(out / "samples.csv", SAMPLE_COLUMNS, res["samples"], True)
    common.write_csv(out / "steps.csv", STEP_COLUMNS, res["steps"], True)
    common.write_csv(out / "sizes.csv", SIZE_COLUMNS, res["sizes"], True)
    figure(res, out / "rigid_disk_limit.png")
    for r in res["sizes"]:
        print(
            f"N = {r[0]}: z* = {r[2]:.4f} ± {r[3]:.4f}, dq = {r[5]:.4g} ± {r[6]:.2g} "
            f"({r[4]} intervals)"
        )
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return common.run_cli("python -m protocols.rigid_disk_limit", _main, args)


if __name__ == "__main__":
    sys.exit(main())
