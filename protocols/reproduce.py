"""Reproductions of published results (docs/REPRODUCTIONS.md), one command each.

    python -m protocols.reproduce NAME --out DIR [--size tiny|small|full | --spec FILE.toml]
        [--seeds 1,2,3] [--pdf] [--overwrite] [--quiet] [--list]

NAME is one of :data:`REPRODUCTIONS`:

* ``triaxial-AC`` -- [Roux-review] sect. 4 (the triaxial part, "Quasistatic triaxial
  compression"), Figs. 22-24, and the triaxial slides of [Roux-lectures-1]: triaxial
  compression of states A and C at σ3 = 100 kPa (:mod:`protocols.reproductions.triaxial`);
* ``ga-zstar`` -- [Roux-review] Fig. 14 and [Roux-lectures-1] ("G has anomalous
  scaling"): the reduced shear modulus g_a against z* (frictionless) and z** (frictional C,
  D) (:mod:`protocols.reproductions.ga`);
* ``oedometric`` -- [Roux-review] sect. 3.1-3.2, 4, Figs. 1, 3, 4, 7, 13, 16: oedometric
  compression of DHi/DHo, DLi/DLo, LLi/LLo to 30 MPa and back
  (:mod:`protocols.reproductions.oedometric`);
* ``isotropic-ABCD`` -- [Roux-review] sect. 3.1-3.2, Figs. 5, 6, 11, 12: isotropic
  compression cycles of A, B, C, D, the force moments, P(f) of the frictionless A0, and
  recipe D against Agnolin & Roux 2007, one change at a time
  (:mod:`protocols.reproductions.isotropic`);
* ``disks-kappa`` -- [Roux-review] sect. 6, Figs. 26-29: disks at κ = 1e3, 1e4, 1e5, the
  stress probes and the σ12 increments (:mod:`protocols.reproductions.disks`);
* ``critical-ADL`` -- [Roux-review] sect. 3.3, Figs. 9-10: triaxial compression of A, D
  and L to the critical state at σ3 = 100 kPa, the plateau q/σ3, Φ, z* and fabric c~2
  (:mod:`protocols.reproductions.critical`);
* ``triaxial-frictionless`` -- [Roux-lectures-1], "Triaxial tests on frictionless spheres":
  q/p raised stepwise at constant p, Φ, ε3 and χ = 3<n_z²> − 1 against the stress ratio,
  the internal friction angle (:mod:`protocols.reproductions.frictionless`);
* ``quasi-elastic`` -- [Roux-review] sect. 5.3 (and 4.4, Figs. 19-20): the quasi-elastic
  range of states A at constant σ3 = 10 kPa, 100 kPa, 1 MPa, loading and unloading
  (:mod:`protocols.reproductions.quasi_elastic`);
* ``cohesive-compaction`` -- [Roux-lectures-1], "Plastic compaction of cohesive system":
  1/Φ against ln P* of wet (capillary) packings with and without rolling resistance over a
  pressure cycle, the tensile forces, and "dried at high pressure then uncompressed"
  against the cohesionless D (:mod:`protocols.reproductions.cohesive`).

The sizes are the specs ``reproductions/NAME-SIZE.toml`` (``tiny``: the chain test of the
suite, seconds; ``small``: the reduced size that fits a 2-core machine; ``full``: the
references' size, for a cluster); ``--spec`` takes another file of the same format.
Every protocol run is a step (:mod:`protocols.reproductions.steps`): a ``python -m`` command
run once, its record in ``DIR/steps/`` (command, wall and CPU seconds), so the same
command again recomputes nothing and an interrupted reproduction continues where it
stopped. States are kept in ``DIR/states/`` and shared by the reproductions run into the
same DIR (an identical step is run once).

Outputs in ``DIR/NAME/``: ``NAME.png`` (``--pdf``: also ``NAME.pdf``), the figure with the
published values drawn in; ``NAME.json``, the measured values (mean, standard deviation,
N and the per-sample values of every quantity), the published ones, the verdicts, the
spec, the command and the cost (CPU seconds summed over the steps, cached ones included,
and the wall time of this invocation).

DIR may be new, or one of an earlier run of the same reproduction and size (then the
cached steps are reused; other ``--seeds`` are allowed); a DIR holding a different spec's
results for NAME is refused unless ``--overwrite``. Exit status: 0, 2 on a bad command line or spec,
5 when a step failed (its log is named).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import tomllib

from protocols.reproductions.steps import (
    SpecError,  # noqa: F401 (SpecError: this module's API)
    StepError,
)

REPRODUCTIONS = (
    "triaxial-AC",
    "ga-zstar",
    "oedometric",
    "isotropic-ABCD",
    "disks-kappa",
    "critical-ADL",
    "triaxial-frictionless",
    "quasi-elastic",
    "cohesive-compaction",
)
MODULES = {
    "triaxial-AC": ".reproductions.triaxial",
    "ga-zstar": ".reproductions.ga",
    "oedometric": ".reproductions.oedometric",
    "isotropic-ABCD": ".reproductions.isotropic",
    "disks-kappa": ".reproductions.disks",
    "critical-ADL": ".reproductions.critical",
    "triaxial-frictionless": ".reproductions.frictionless",
    "quasi-elastic": ".reproductions.quasi_elastic",
    "cohesive-compaction": ".reproductions.cohesive",
}
SIZES = ("tiny", "small", "full")
SPEC_DIR = Path(__file__).resolve().parent.parent / "reproductions"
EXIT_STEP_FAILED = 5


def spec_path(name: str, size: str) -> Path:
    return SPEC_DIR / f"{name}-{size}.toml"


def load_spec(path: Path, name: str) -> dict:
    try:
        spec = tomllib.loads(Path(path).read_text())
    except FileNotFoundError:
        raise SpecError(f"no spec file {path}") from None
    except tomllib.TOMLDecodeError as e:
        raise SpecError(f"{path}: not TOML: {e}") from None
    r = spec.get("reproduction")
    if not isinstance(r, dict):
        raise SpecError(f"{path}: no [reproduction] section")
    if r.get("name") != name:
        raise SpecError(f"{path}: [reproduction] name = {r.get('name')!r}, not {name!r}")
    for key in ("grains", "seeds"):
        if key not in r:
            raise SpecError(f"{path}: [reproduction] needs {key!r}")
    if not isinstance(r["grains"], int) or r["grains"] < 2:
        raise SpecError(f"{path}: grains must be an integer >= 2")
    if (
        not isinstance(r["seeds"], list)
        or not r["seeds"]
        or not all(isinstance(s, int) for s in r["seeds"])
    ):
        raise SpecError(f"{path}: seeds must be a non-empty list of integers")
    return spec


def _same_but_seeds(a, b) -> bool:
    """Whether two specs differ at most in their seeds (other seeds reuse the cache)."""
    if not isinstance(a, dict) or not isinstance(b, dict):
        return False

    def strip(s):
        return {
            **s,
            "reproduction": {k: v for k, v in s.get("reproduction", {}).items() if k != "seeds"},
        }

    return strip(a) == strip(b)


def _seeds(text: str) -> list[int]:
    try:
        seeds = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--seeds: not a list of integers: {text!r}") from None
    if not seeds:
        raise argparse.ArgumentTypeError("--seeds: empty")
    return seeds


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m protocols.reproduce",
        description="Run a reproduction of published results (docs/REPRODUCTIONS.md): its "
        "protocol runs (cached in DIR), the figure with the published values, "
        "the JSON of measured values and the cost.",
    )
    p.add_argument("name", choices=REPRODUCTIONS, help="which reproduction")
    p.add_argument(
        "--out",
        required=True,
        metavar="DIR",
        help="directory of the runs and results (made if missing; reused)",
    )
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--size",
        choices=SIZES,
        default="small",
        help="spec reproductions/NAME-SIZE.toml (default: small)",
    )
    g.add_argument("--spec", metavar="FILE.toml", help="another spec file of that format")
    p.add_argument(
        "--seeds", type=_seeds, default=None, help="comma-separated seeds, instead of the spec's"
    )
    p.add_argument("--pdf", action="store_true", help="also write the figure as PDF")
    p.add_argument(
        "--overwrite", action="store_true", help="replace results of another spec for NAME in DIR"
    )
    p.add_argument(
        "--list",
        action="store_true",
        help="print the steps (commands) and exit without running them",
    )
    p.add_argument(
        "--analyse-only",
        action="store_true",
        help="run no step: analyse the finished ones (a campaign in progress; "
        "quantities without their runs are reported as not run)",
    )
    p.add_argument(
        "--markdown",
        action="store_true",
        help="also print the rows of docs/REPRODUCTIONS.md for the results",
    )
    p.add_argument("--quiet", action="store_true", help="no step messages")
    return p


def _fmt(x) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    return f"{x:.3g}"


def markdown_rows(result: dict, labels: dict) -> str:
    """One table row per quantity: quantity, published, ours (mean ± std, N), verdict."""
    out = []
    for key, q in result["quantities"].items():
        what, pub = labels[key] if key in labels else (key, _fmt(q.get("published")))
        if "per_pressure" in q:
            ns = sorted({v["n"] for v in q["per_pressure"].values()})
            ours = (
                f"spread {_fmt(q.get('spread'))} over {q.get('n', 0)} pressures "
                f"({'/'.join(map(str, ns))} sample(s) each): "
                + ", ".join(
                    f"{float(p) / 1e3:g} kPa: {_fmt(v['mean'])}"
                    for p, v in q["per_pressure"].items()
                )
            )
        else:
            ours = f"{_fmt(q.get('mean'))} ± {_fmt(q.get('std'))} (N = {q.get('n', 0)})"
            missing = len(q.get("values", [])) - q.get("n", 0)
            if missing > 0:
                ours += f" ({missing} more without a value: none within the run)"
            if q.get("note"):
                ours += f"; {q['note']}"
        out.append(f"| {what} | {pub} | {ours} | {q.get('verdict', '')} |")
    return "\n".join(out)


def _module(name: str):
    """The module of reproduction ``name`` (its ``plan``, ``analyse`` and ``LABELS``)."""
    import importlib

    return importlib.import_module(MODULES[name], __package__)


PROG = "python -m protocols.reproduce"


def _error(msg: str, rc: int = 2) -> int:
    print(f"{PROG}: error: {msg}", file=sys.stderr)
    return rc


def _refuses_dir(outdir: Path, spec: dict, name: str, overwrite: bool) -> bool:
    """Whether ``outdir`` holds another spec's results for ``name`` (and no --overwrite)."""
    marker = outdir / "spec.json"
    if not marker.exists() or overwrite:
        return False
    try:
        old = json.loads(marker.read_text())
    except (OSError, ValueError):
        old = None
    return not _same_but_seeds(old, spec)


def _run_steps(steps, root: Path, args) -> list:
    """The records of ``steps`` (run, cached, or with --analyse-only the finished ones)."""
    from protocols.reproductions.steps import run_step

    records = []
    for s in steps:
        if args.analyse_only:
            rec = root / "steps" / f"{s.name}.json"
            if rec.exists():
                records.append(dict(json.loads(rec.read_text()), cached=True))
            continue
        records.append(run_step(s, root, quiet=args.quiet))
    return records


def _cost(records, steps, t0: float, t_analysis: float) -> dict:
    cost = dict(
        cpu_s_steps=round(sum(r["cpu_s"] for r in records), 1),
        cpu_s_analysis=round(time.process_time() - t_analysis, 1),
        wall_s_this_run=round(time.perf_counter() - t0, 1),
        steps=len(records),
        steps_cached=sum(bool(r["cached"]) for r in records),
        steps_planned=len(steps),
    )
    cost["core_hours"] = round((cost["cpu_s_steps"] + cost["cpu_s_analysis"]) / 3600, 4)
    return cost


def _command(args, path: Path) -> str:
    return " ".join(
        [PROG, args.name, "--out", "DIR"]
        + ([f"--spec {path.name}"] if args.spec else [f"--size {args.size}"])
        + ([f"--seeds {','.join(map(str, args.seeds))}"] if args.seeds else [])
        + (["--analyse-only"] if args.analyse_only else [])
    )


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    path = Path(args.spec) if args.spec else spec_path(args.name, args.size)
    try:
        spec = load_spec(path, args.name)
    except SpecError as e:
        return _error(str(e))
    if args.seeds:
        spec["reproduction"]["seeds"] = args.seeds
    mod = _module(args.name)
    root = Path(args.out)
    if root.exists() and not root.is_dir():
        return _error(f"--out {root} is not a directory")
    try:
        steps = mod.plan(spec)
    except SpecError as e:
        return _error(f"{path}: {e}")
    if args.list:
        for s in steps:
            print(s.display())
        return 0
    outdir = root / args.name
    if _refuses_dir(outdir, spec, args.name, args.overwrite):
        return _error(
            f"{outdir} holds results of another spec of {args.name}; "
            "use another --out or --overwrite"
        )
    outdir.mkdir(parents=True, exist_ok=True)
    (outdir / "spec.json").write_text(json.dumps(spec, indent=1))
    t0 = time.perf_counter()
    try:
        records = _run_steps(steps, root, args)
    except StepError as e:
        return _error(str(e), EXIT_STEP_FAILED)
    except KeyboardInterrupt:
        print(
            f"{PROG}: interrupted; finished steps are kept (run the same command again)",
            file=sys.stderr,
        )
        return 130
    t_analysis = time.process_time()
    result = mod.analyse(spec, root, outdir, pdf=args.pdf)
    cost = _cost(records, steps, t0, t_analysis)
    result.update(
        reproduction=args.name,
        spec_file=path.name,
        spec=spec,
        cost=cost,
        command=_command(args, path),
        steps=records,
    )
    (outdir / f"{args.name}.json").write_text(json.dumps(result, indent=1, default=float))
    if args.markdown:
        print(markdown_rows(result, mod.LABELS))
    if not args.quiet:
        print(
            f"wrote {outdir / (args.name + '.json')} and {outdir / (args.name + '.png')}; "
            f"cost {cost['core_hours']:.3f} core-hours",
            file=sys.stderr,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
