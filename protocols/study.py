"""Studies: campaigns of runs as a Dask task graph (docs/FORMATS.md section 3).

    python -m protocols.study SPEC.toml --out DIR [--workers N] [--scheduler ADDRESS]
        [--threads T] [--list] [--quiet]

Every combination of the spec's recipes, pressures and seeds is assembled
(:mod:`protocols.assemble`); then, where the spec asks, each assembled state is loaded
triaxially at σ3 = its pressure (:mod:`protocols.triaxial`), taken through an isotropic or
oedometric cycle (:mod:`protocols.isotropic`, :mod:`protocols.oedometric`), probed for its
moduli (:mod:`probes.moduli`, with the Voigt and Reuss estimates of :mod:`probes.estimates`;
also every level of the cycles) and by static stress probes (:mod:`probes.stress_probes`).

The spec (TOML; every key optional unless marked; SI units)::

    [study]
    name = "roux-isotropic-small"
    recipes = ["A", "D"]          # required: assembly recipes (A, B, C, D, L)
    grains = 64                   # required
    pressures = [1e4]             # required (Pa)
    seeds = [1, 2]                # required: one realisation per seed
    inertial_number = 1e-3        # assembly (Eq. 4 of [Roux-review])
    platform = "auto"             # engine platform (Numba, CUDA, ...)
    threads = 1                   # engine/BLAS threads per task (see Cores below)
    tolerances = "default"        # "default" (1e-3, 1e-3, 1e-6), "fast" (1e-2, 1e-2, 1e-4)
                                  # or {stress = .., force = .., kinetic = ..}
    max_steps = 50000000          # per protocol stage

    [assembly]                    # extra options of protocols.assemble.assemble:
    damping = 0.5                 # damping, friction, assembly_friction, polydispersity,
                                  # diameter, gas_fraction, dilation, agitation,
                                  # agitation_time, reduced_pressure, bridge_volume,
                                  # young, poisson, density (the grains' material)

    [triaxial]                    # one test per assembled state, σ3 = its pressure
    constant_pressure = false     # true: p = tr σ/3 held at the pressure instead of σ3
    axial_strain = 0.01           # required in the section
    inertial_number = 1e-4
    row_strain = 1e-4
    stops = [0.001, 0.002]        # creep stops (axial strains): equilibrated states saved
                                  # along the path for probing ([fluctuation])

    [isotropic]                   # cycle P -> max_pressure -> P by factors
    max_pressure = 1e8            # required in the section
    factor = 3.1622776601683795
    unload = true
    inertial_number = 1e-3

    [oedometric]                  # cycle σzz -> max_axial_stress -> σzz (K0)
    max_axial_stress = 1e7        # required in the section
    factor = 3.1622776601683795
    unload = true

    [moduli]                      # moduli of every assembled state and cycle level
    geometric = false             # add K(2)
    tangential = "mindlin"        # or "none"; default: the state's contact model
    levels = true                 # also the levels of the cycles

    [probes]                      # static directional stress probes of assembled states
    directions = 16
    relative_amplitude = 1e-3     # |dσ| / p
    axis = 2

    [fluctuation]                 # [LaRagione2024] comparison along the triaxial path
    directions = 36               # static stress probes at every creep stop of [triaxial]
    relative_amplitude = 1e-3     # |dσ| / p
    fit_max = 3.0                 # coordination fit k(γ/Θ0) over 0 <= γ/Θ0 <= fit_max
    g_max = 3.0                   # model searched for W2 = 0 up to γ/Θ0 = g_max

    [strain_probes]               # [LaRagione2024] as the paper made it
    alphas = [110, 115, 120]      # (protocols.studies.laragione): strain probes (degrees,
    rho = 1e-6                    # Rendulic plane; default 110-160 by 5) at every creep stop
                                  # of [triaxial] with constant_pressure = true, static stress
                                  # probes beside them

The [fluctuation] section (needs [triaxial] with ``stops``) adds, per assembled state, a
``fluctuation`` task: static stress probes (:mod:`probes.stress_probes`) of every creep-stop
state of the triaxial test (a stop passed while the sample creeps at an earlier one is
skipped by protocols.triaxial, so there can be fewer states than stops), Θ0 from the
assembled state ([LaRagione2024] Eq. 42,
:func:`probes.fluctuation.theta0_from_pressure`), γ/Θ0 along the test, the quadratic fit of
the coordination k (z, contacts per grain) against γ/Θ0 (the paper's Fig. 3: 0.5, -1.6, 6),
the model of :mod:`probes.fluctuation` with that fit (``--k-fit``, k0 = the fit at γ = 0)
and its first vanishing of W2, and the measured one: the first stop where the smallest
normalised second-order work dσ:dε/(|dσ||dε|) of the probes is <= 0, interpolated
linearly in γ/Θ0 from the stop before. ``DIR/second_order_work.csv`` and
``figures/second_order_work.png`` put them side by side.

Tasks and the cache: each task (one protocol or probe run) is keyed by a hash of its kind,
its parameters, the keys of its inputs and the version of its code
(:data:`protocols.studies.tasks.VERSIONS`); its outputs live in ``DIR/tasks/KEY/``, written
in a temporary directory and renamed into place when complete. A task whose directory
exists is not run again: a second invocation recomputes nothing, and changing a parameter
changes the keys of that task and of the tasks depending on it only. A failed task is
reported by name (standard error, ``DIR/failures.csv``, its traceback under
``DIR/failures/``), the tasks depending on it are skipped, the others go on, and the next
invocation tries the failed ones again. Tasks go to Dask as their inputs complete; a
progress bar counts them.

Runs that share DIR (a resubmitted cluster job while the old one still runs, two jobs of
one campaign; :mod:`protocols.studies.tasks` for the details): every task is computed under a
lock on ``DIR/tasks/.locks/KEY.lock`` held by the worker process computing it. A second
run neither removes a live task's temporary directory nor computes that task again: it
says so, goes on with the other tasks, and asks again every :data:`HELD_POLL` seconds; it
takes the result once the other run has it (counted ``by_other_run`` in last_run.json),
or computes the task if the other run died first. Temporary directories of dead runs
(lock free) are removed, with a message.
A cached result that does not parse (truncated result.json or HDF5 file) is computed again
after a one-line warning. A Dask worker killed during a task is replaced (LocalCluster) and
the task run again; a task whose workers keep dying (``distributed.scheduler.allowed-failures``)
is reported as failed. Ctrl-C or SIGTERM stops the run: finished tasks are kept, and the
same command continues.

Outputs (rewritten from the cache at every invocation): ``DIR/results.csv`` (one row per
recipe, pressure and seed; columns :data:`RESULT_COLUMNS`, those of absent sections
omitted), ``DIR/isotropic.csv`` and ``DIR/oedometric.csv`` (one row per level, with the
moduli of the level), ``DIR/stress_probes.csv``, ``DIR/second_order_work.csv``
([fluctuation]: one row per creep stop), ``DIR/states/`` (hard links to the task
states under readable names), ``DIR/figures/*.png`` (:mod:`protocols.studies.report`),
``DIR/failures.csv``, ``DIR/spec.toml`` (the spec of the last invocation) and
``DIR/last_run.json`` (which tasks were cached, computed, failed, skipped; wall time).

Cores (:mod:`openmm_gran.parallel`): one task per Dask worker process with one Dask thread;
inside a task the engine and BLAS use ``threads`` threads. The default LocalCluster has
cores // threads workers. With ``--scheduler`` the tasks go to an existing cluster, whose
workers must share DIR's file system and should be started with one thread each
(README: a dask-jobqueue SLURM example).

Exit status: 0 when every task succeeded, 4 when some failed (the other results are
written), 2 on a bad spec or command line.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import math
import os
import sys
import time
import traceback
import uuid
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from protocols.studies.files import RESULT_COLUMNS  # noqa: F401 (names of the study layout)

from .common import Interrupted, ProtocolError, run_cli

if TYPE_CHECKING:  # the annotations only
    from collections.abc import Callable

EXIT_TASKS_FAILED = 4
#: seconds between two submissions of a task that another run is computing
HELD_POLL = 2.0

STUDY_KEYS = {
    "name": str,
    "recipes": list,
    "grains": int,
    "pressures": list,
    "seeds": list,
    "inertial_number": float,
    "platform": str,
    "threads": int,
    "tolerances": (str, dict),
    "max_steps": int,
}
ASSEMBLY_KEYS = {
    "damping": float,
    "friction": float,
    "assembly_friction": float,
    "polydispersity": float,
    "diameter": float,
    "gas_fraction": float,
    "dilation": float,
    "agitation": float,
    "agitation_time": float,
    "reduced_pressure": float,
    "bridge_volume": float,
    # the grains' material (Pa, -, kg/m^3; default glass): [LaRagione2024]
    "young": float,
    "poisson": float,
    "density": float,
}
TRIAXIAL_KEYS = {
    "axial_strain": float,
    "inertial_number": float,
    "row_strain": float,
    "max_steps": int,
    "tolerances": (str, dict),
    "stops": list,
    "constant_pressure": bool,
}
CYCLE_KEYS = {
    "factor": float,
    "unload": bool,
    "inertial_number": float,
    "max_steps": int,
    "tolerances": (str, dict),
}
ISOTROPIC_KEYS = dict(CYCLE_KEYS, max_pressure=float)
OEDOMETRIC_KEYS = dict(CYCLE_KEYS, max_axial_stress=float)
MODULI_KEYS = {"geometric": bool, "tangential": str, "levels": bool}
PROBES_KEYS = {"directions": int, "relative_amplitude": float, "axis": int, "tangential": str}
from protocols.studies.laragione import KEYS as STRAIN_PROBES_KEYS  # noqa: E402 ([strain_probes])

FLUCTUATION_KEYS = {
    "directions": int,
    "relative_amplitude": float,
    "tangential": str,
    "fit_max": float,
    "g_max": float,
}
SECTIONS = {
    "study": STUDY_KEYS,
    "assembly": ASSEMBLY_KEYS,
    "triaxial": TRIAXIAL_KEYS,
    "isotropic": ISOTROPIC_KEYS,
    "oedometric": OEDOMETRIC_KEYS,
    "moduli": MODULI_KEYS,
    "probes": PROBES_KEYS,
    "fluctuation": FLUCTUATION_KEYS,
    "strain_probes": STRAIN_PROBES_KEYS,
}
REQUIRED = {
    "study": ("recipes", "grains", "pressures", "seeds"),
    "triaxial": ("axial_strain",),
    "isotropic": ("max_pressure",),
    "oedometric": ("max_axial_stress",),
}
TOLERANCES = {"default": (1e-3, 1e-3, 1e-6), "fast": (1e-2, 1e-2, 1e-4)}


# ------------------------------------------------------------------ spec
def load_spec(path: str | Path) -> dict:
    """Read and check a study spec (module doc); returns a dict of sections with the
    defaults filled in. Errors name the file, section and key."""
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ProtocolError(f"{path}: no such spec file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ProtocolError(f"{path}: not valid TOML ({exc})") from None
    return check_spec(raw, str(path))


def check_spec(raw: dict, where: str = "spec") -> dict:
    """Check the sections and keys of a parsed spec and fill in the defaults."""
    spec = _check_sections(raw, where)
    if "study" not in spec:
        raise ProtocolError(f"{where}: the [study] section is required")
    st = _check_study(spec["study"], where)
    _section_defaults(spec, st, where)
    if "triaxial" in spec:
        _check_triaxial(spec["triaxial"], where)
    if "fluctuation" in spec:
        _check_fluctuation(spec, where)
    from protocols.studies.laragione import check_spec as check_strain_probes

    check_strain_probes(spec, where, ProtocolError)
    return spec


def _check_sections(raw: dict, where: str) -> dict:
    """The known sections and keys of ``raw``, each value of its type, the required keys
    present."""
    spec = {}
    for sec, val in raw.items():
        if sec not in SECTIONS:
            raise ProtocolError(f"{where}: unknown section [{sec}] (known: {', '.join(SECTIONS)})")
        if not isinstance(val, dict):
            raise ProtocolError(f"{where}: [{sec}] must be a table")
        keys = SECTIONS[sec]
        out = {}
        for k, v in val.items():
            if k not in keys:
                raise ProtocolError(
                    f"{where}: unknown key {k!r} in [{sec}] (known: {', '.join(keys)})"
                )
            out[k] = _typed(v, keys[k], f"{where}: [{sec}] {k}")
        for k in REQUIRED.get(sec, ()):
            if k not in out:
                raise ProtocolError(f"{where}: [{sec}] needs {k!r}")
        spec[sec] = out
    return spec


def _check_study(st: dict, where: str) -> dict:
    """[study]: the lists of recipes, pressures and seeds, and its defaults."""
    for k, typ in (("recipes", str), ("pressures", float), ("seeds", int)):
        if not st[k]:
            raise ProtocolError(f"{where}: [study] {k} is empty")
        st[k] = [_typed(v, typ, f"{where}: [study] {k}") for v in st[k]]
        if len(set(st[k])) != len(st[k]):
            raise ProtocolError(f"{where}: [study] {k} has repeated values {st[k]}")
    st["recipes"] = [r.upper() for r in st["recipes"]]
    st.setdefault("inertial_number", 1e-3)
    st.setdefault("platform", "auto")
    st.setdefault("threads", 1)
    st.setdefault("tolerances", "default")
    st.setdefault("max_steps", 50_000_000)
    st["tolerances"] = _tolerances(st["tolerances"], f"{where}: [study] tolerances")
    if st["threads"] < 1:
        raise ProtocolError(f"{where}: [study] threads must be >= 1, got {st['threads']}")
    return st


#: the defaults of the optional sections
SECTION_DEFAULTS = (
    ("triaxial", dict(inertial_number=1e-4, row_strain=1e-4)),
    ("isotropic", dict(factor=math.sqrt(10.0), unload=True, inertial_number=1e-3)),
    ("oedometric", dict(factor=math.sqrt(10.0), unload=True, inertial_number=1e-3)),
    ("moduli", dict(geometric=False, tangential=None, levels=True)),
    ("probes", dict(directions=16, relative_amplitude=1e-3, axis=2, tangential=None)),
    (
        "fluctuation",
        dict(directions=36, relative_amplitude=1e-3, tangential=None, fit_max=3.0, g_max=3.0),
    ),
)


def _section_defaults(spec: dict, st: dict, where: str) -> None:
    """The defaults of the sections present (their tolerances and step limits those of
    [study] unless given)."""
    spec.setdefault("assembly", {})
    for sec, defaults in SECTION_DEFAULTS:
        if sec in spec:
            s = spec[sec]
            for k, v in defaults.items():
                s.setdefault(k, v)
            if "tolerances" in SECTIONS[sec]:
                s["tolerances"] = _tolerances(
                    s.get("tolerances", st["tolerances"]), f"{where}: [{sec}] tolerances"
                )
                s.setdefault("max_steps", st["max_steps"])


def _check_triaxial(t: dict, where: str) -> None:
    """[triaxial] stops: increasing, inside (0, axial_strain), more than a row apart."""
    stops = [_typed(v, float, f"{where}: [triaxial] stops") for v in t.get("stops", [])]
    if stops:
        if any(b <= a for a, b in zip(stops, stops[1:])):
            raise ProtocolError(f"{where}: [triaxial] stops must increase, got {stops}")
        if not 0 < stops[0] or not stops[-1] < t["axial_strain"]:
            raise ProtocolError(
                f"{where}: [triaxial] stops must lie in (0, axial_strain"
                f" = {t['axial_strain']:g}), got {stops}"
            )
        gaps = np.diff([0.0] + stops)
        if np.any(gaps <= t["row_strain"]):
            raise ProtocolError(
                f"{where}: [triaxial] stops must be more than row_strain "
                f"= {t['row_strain']:g} apart (and from 0), got {stops}"
            )
    t["stops"] = stops


def _check_fluctuation(spec: dict, where: str) -> None:
    """[fluctuation] probes the creep stops: it needs them, and positive parameters."""
    f = spec["fluctuation"]
    if "triaxial" not in spec or not spec["triaxial"]["stops"]:
        raise ProtocolError(
            f"{where}: [fluctuation] probes the creep stops of the "
            "triaxial test: it needs [triaxial] with stops"
        )
    for k in ("directions",):
        if f[k] < 4:
            raise ProtocolError(f"{where}: [fluctuation] {k} must be >= 4, got {f[k]}")
    for k in ("relative_amplitude", "fit_max", "g_max"):
        if not f[k] > 0:
            raise ProtocolError(f"{where}: [fluctuation] {k} must be > 0, got {f[k]}")


def _typed(v, typ, where):
    if isinstance(typ, tuple):
        if not isinstance(v, typ):
            raise ProtocolError(
                f"{where}: expected {' or '.join(t.__name__ for t in typ)}, got {v!r}"
            )
        return v
    if typ is float and isinstance(v, (int, float)) and not isinstance(v, bool):
        return float(v)
    if typ is int and isinstance(v, int) and not isinstance(v, bool):
        return int(v)
    if isinstance(v, typ) and not (typ is int and isinstance(v, bool)):
        return v
    raise ProtocolError(f"{where}: expected {typ.__name__}, got {v!r}")


def _tolerances(v, where) -> dict:
    if isinstance(v, dict):
        t = dict(zip(("stress", "force", "kinetic"), TOLERANCES["default"]))
        for k, x in v.items():
            if k not in t:
                raise ProtocolError(f"{where}: unknown criterion {k!r} (stress, force, kinetic)")
            t[k] = _typed(x, float, f"{where}.{k}")
        return t
    if v not in TOLERANCES:
        raise ProtocolError(f"{where}: {v!r} is not one of {', '.join(TOLERANCES)} or a table")
    return dict(zip(("stress", "force", "kinetic"), TOLERANCES[v]))


# ------------------------------------------------------------------ task graph
@dataclasses.dataclass
class Task:
    """One run: ``kind`` (a key of studies.tasks.RUNNERS), its parameters, its inputs
    (role -> (name of the input task, file in that task's directory)), and the
    (recipe, pressure, seed, path, level) it belongs to."""

    name: str
    kind: str
    params: dict
    deps: dict
    recipe: str
    pressure: float
    seed: int
    path: str = ""
    level: int | None = None
    key: str = ""


def task_key(kind: str, params: dict, dep_keys: dict) -> str:
    """Hash of the kind, its code version, the parameters and the inputs' keys (16 hex)."""
    from protocols.studies.tasks import VERSIONS

    blob = json.dumps(
        {"kind": kind, "version": VERSIONS[kind], "params": _canon(params), "inputs": dep_keys},
        sort_keys=True,
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _canon(v):
    """Numbers compared by value (1e4 == 10000), for the keys."""
    if isinstance(v, dict):
        return {k: _canon(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_canon(x) for x in v]
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return repr(float(v))
    return v


def _probe_tasks(spec, st, tag, grp, asm) -> list[Task]:
    """The probes task of a state (a list: none without the [probes] section)."""
    tasks = []
    if "probes" in spec:
        pr = spec["probes"]
        tasks.append(
            Task(
                f"probes[{tag}]",
                "probes",
                dict(
                    directions=pr["directions"],
                    relative_amplitude=pr["relative_amplitude"],
                    axis=pr["axis"],
                    tangential=pr["tangential"],
                ),
                {"state": (asm.name, "state.h5")},
                **grp,
            )
        )
    return tasks


def _moduli_tasks(spec, tag, grp, states) -> list[Task]:
    """The moduli tasks of the states (the assembled one, and the levels of the cycles if asked)."""
    tasks = []
    if "moduli" in spec:
        m = spec["moduli"]
        for src, f, path, k in states:
            if k is not None and not m["levels"]:
                continue
            lab = tag if k is None else f"{tag} {path} level {k}"
            tasks.append(
                Task(
                    f"moduli[{lab}]",
                    "moduli",
                    dict(geometric=m["geometric"], tangential=m["tangential"]),
                    {"state": (src.name, f)},
                    **grp,
                    path=path,
                    level=k,
                )
            )
    return tasks


def _cycle_tasks(spec, st, tag, grp, p, asm, states) -> list[Task]:
    """The isotropic and oedometric cycles of a state; their levels appended to ``states``."""
    from .isotropic import level_path, pressure_levels

    tasks = []
    for path, hi in (("isotropic", "max_pressure"), ("oedometric", "max_axial_stress")):
        if path not in spec:
            continue
        c = spec[path]
        cyc = Task(
            f"{path}[{tag}]",
            path,
            dict(
                max_stress=c[hi],
                start=p,
                factor=c["factor"],
                unload=c["unload"],
                inertial_number=c["inertial_number"],
                platform=st["platform"],
                tolerances=c["tolerances"],
                max_steps=c["max_steps"],
            ),
            {"state": (asm.name, "state.h5")},
            **grp,
            path=path,
        )
        tasks.append(cyc)
        levels = pressure_levels(p, c[hi], c["factor"], c["unload"])
        for k, (lp, d) in enumerate(levels):
            states.append((cyc, "levels/" + level_path(".", k, lp, d).name, path, k))
    return tasks


def _triaxial_tasks(spec, st, tag, grp, p, asm) -> list[Task]:
    """The triaxial test of a state and the tasks on it (fluctuation, strain probes)."""
    tasks = []
    if "triaxial" in spec:
        t = spec["triaxial"]
        tp = dict(
            lateral_stress=p,
            axial_strain=t["axial_strain"],
            inertial_number=t["inertial_number"],
            row_strain=t["row_strain"],
            platform=st["platform"],
            tolerances=t["tolerances"],
            max_steps=t["max_steps"],
        )
        if t["stops"]:  # (absent: the keys of earlier studies hold)
            tp["stops"] = list(t["stops"])
        if t.get("constant_pressure"):  # (idem)
            tp["constant_pressure"] = True
        tx = Task(f"triaxial[{tag}]", "triaxial", tp, {"state": (asm.name, "state.h5")}, **grp)
        tasks.append(tx)
        if "fluctuation" in spec:
            tasks += fluctuation_tasks(spec, tag, grp, asm, tx)
        if "strain_probes" in spec:
            from protocols.studies.laragione import tasks as strain_probe_tasks

            tasks += strain_probe_tasks(spec, tag, grp, asm, tx, Task)
    return tasks


def build_tasks(spec: dict) -> list[Task]:
    """The tasks of a checked spec, inputs before the tasks using them; keys filled in."""
    st = spec["study"]
    tasks: list[Task] = []
    for recipe in st["recipes"]:
        for p in st["pressures"]:
            for seed in st["seeds"]:
                tag = f"{recipe} P={p:g} seed={seed}"
                grp = dict(recipe=recipe, pressure=p, seed=seed)
                asm = Task(
                    f"assemble[{tag}]",
                    "assemble",
                    dict(
                        recipe=recipe,
                        grains=st["grains"],
                        pressure=p,
                        seed=seed,
                        inertial_number=st["inertial_number"],
                        platform=st["platform"],
                        tolerances=st["tolerances"],
                        max_steps=st["max_steps"],
                        options=dict(spec["assembly"]),
                    ),
                    {},
                    **grp,
                )
                tasks.append(asm)
                states = [(asm, "state.h5", "", None)]
                tasks += _triaxial_tasks(spec, st, tag, grp, p, asm)
                tasks += _cycle_tasks(spec, st, tag, grp, p, asm, states)
                tasks += _moduli_tasks(spec, tag, grp, states)
                tasks += _probe_tasks(spec, st, tag, grp, asm)
    by = {}
    for t in tasks:
        t.key = task_key(t.kind, t.params, {r: [by[n].key, f] for r, (n, f) in t.deps.items()})
        by[t.name] = t
    return tasks


def fluctuation_tasks(spec: dict, tag: str, grp: dict, asm: Task, tx: Task) -> list[Task]:
    """The fluctuation task of one triaxial test ``tx`` (module doc): it probes the
    creep-stop states found in the test's ``stops/`` directory (a stop passed during the
    creep of an earlier one is skipped by the protocol, so there may be fewer states than
    stops) and compares their second-order work with [LaRagione2024]."""
    f = spec["fluctuation"]
    return [
        Task(
            f"fluctuation[{tag}]",
            "fluctuation",
            dict(
                directions=f["directions"],
                relative_amplitude=f["relative_amplitude"],
                tangential=f["tangential"],
                fit_max=f["fit_max"],
                g_max=f["g_max"],
            ),
            {
                "state": (asm.name, "state.h5"),
                "table": (tx.name, "table.csv"),
                "stops": (tx.name, "stops"),
            },
            **grp,
        )
    ]


# ------------------------------------------------------------------ running
def run_study(
    spec: dict,
    out: str | Path,
    workers: int | None = None,
    scheduler: str | None = None,
    threads: int | None = None,
    progress: bool = True,
    spec_text: str | None = None,
    log: Callable[[str], None] | None = None,
) -> dict:
    """Run (or complete) the study of a checked ``spec`` in directory ``out`` (module doc).
    Returns the summary also written to DIR/last_run.json."""
    from protocols.studies.report import write_outputs

    log = log or (lambda s: print(s, file=sys.stderr, flush=True))
    t0 = time.perf_counter()
    out = Path(out).resolve()
    tasks_dir = out / "tasks"
    tasks_dir.mkdir(parents=True, exist_ok=True)
    from protocols.studies.tasks import remove_leftovers

    # leftovers of killed runs (their task lock is free); a live run's are kept
    remove_leftovers(tasks_dir, log=log)
    threads = int(threads or spec["study"]["threads"])
    tasks = build_tasks(spec)
    results = _cached_results(tasks, tasks_dir, log)
    cached = sorted(results)
    todo = [t for t in tasks if t.name not in results]
    log(f"study: {len(tasks)} tasks, {len(cached)} already in {out}, {len(todo)} to run")
    run = _TaskRun(out, tasks, todo, results, threads, log)
    if todo:
        run.run(workers, scheduler, progress)
    write_outputs(out, spec, tasks, results, run.failures, spec_text)
    from protocols.studies.laragione import write_outputs as write_strain_probes

    write_strain_probes(out, spec, tasks, results)
    failures = run.failures
    summary = dict(
        tasks=len(tasks),
        cached=cached,
        computed=sorted(run.computed),
        by_other_run=sorted(run.reused),
        failed=sorted(n for n, (s, _) in failures.items() if s == "failed"),
        skipped=sorted(n for n, (s, _) in failures.items() if s == "skipped"),
        errors={n: e for n, (_, e) in failures.items()},
        threads=threads,
        seconds=time.perf_counter() - t0,
    )
    _write_json(out / "last_run.json", summary)
    log(
        f"study: {len(run.computed)} computed, {len(cached)} cached, "
        + (f"{len(run.reused)} computed by another run, " if run.reused else "")
        + f"{len(summary['failed'])} "
        f"failed, {len(summary['skipped'])} skipped in {summary['seconds']:.1f} s; "
        f"results in {out / 'results.csv'}"
    )
    for n in summary["failed"]:
        log(f"study: failed task {n}: {summary['errors'][n]}")
    return summary


def _cached_results(tasks, tasks_dir: Path, log) -> dict:
    """The results of the tasks already in ``tasks_dir`` (a damaged one is computed
    again, with a warning)."""
    from protocols.studies.tasks import check_result

    results: dict = {}
    for t in tasks:
        res, problem = check_result(tasks_dir / t.key, t.key)
        if res is not None:
            results[t.name] = res
        elif problem is not None:
            log(f"study: warning: cached {t.name} (tasks/{t.key}): {problem}; computing it again")
    return results


class _TaskRun:
    """The tasks of a study still to do, run on Dask: each submitted when its inputs are
    done, a task held by another run asked again later, failures recorded (their
    dependants skipped), one progress bar."""

    def __init__(self, out: Path, tasks, todo, results: dict, threads: int, log):
        self.out, self.tasks_dir, self.todo = out, out / "tasks", todo
        self.by = {t.name: t for t in tasks}
        self.results, self.threads, self.log = results, threads, log
        self.failures: dict = {}
        self.computed: list = []
        self.reused: list = []
        self.bar = None

    def run(self, workers, scheduler, progress: bool) -> None:
        from openmm_gran.parallel import dask_client

        if progress:
            from openmm_gran.reporters import progress_bar

            self.bar = progress_bar(len(self.todo), desc="study", unit="task", dynamic_ncols=True)
        try:
            with dask_client(workers, scheduler, self.threads) as client:
                self.log(
                    f"study: Dask scheduler {client.scheduler.address}, "
                    f"{len(client.scheduler_info()['workers'])} workers"
                )
                self._loop(client)
        except KeyboardInterrupt:
            if self.bar is not None:
                self.bar.close()
            raise Interrupted(
                f"{len(self.computed)} tasks finished by this run are kept "
                f"in {self.tasks_dir}; run the same command again to "
                "continue (the tasks in progress are computed again)"
            ) from None
        if self.bar is not None:
            self.bar.close()

    def _loop(self, client) -> None:
        from distributed import as_completed

        self.client = client
        self.futures, self.submitted = {}, set()
        self.held: dict = {}  # name -> (task, next try): held by another run
        self.attempts: dict = {}
        self.announced: set = set()
        self.pending = as_completed()
        self._submit_ready()
        while self.futures or self.held:
            got = self.pending.next_batch(block=False) if self.pending.has_ready() else []
            for fut in got:
                self._finished(fut)
            now = time.monotonic()
            for name, (t, when) in list(self.held.items()):
                if when <= now:  # finished by the other run, or free now
                    del self.held[name]
                    self._submit(t)
            if got:
                self._submit_ready()
            else:
                time.sleep(0.05)

    def _submit(self, t) -> None:
        from protocols.studies.tasks import execute

        inputs = {r: str(self.tasks_dir / self.by[n].key / f) for r, (n, f) in t.deps.items()}
        self.attempts[t.name] = self.attempts.get(t.name, 0) + 1
        fut = self.client.submit(
            execute,
            t.kind,
            t.params,
            inputs,
            str(self.tasks_dir),
            t.key,
            self.threads,
            key=f"{t.kind}-{t.key}-{self.attempts[t.name]}",
            pure=False,
        )
        self.futures[fut.key] = t
        self.submitted.add(t.name)
        self.pending.add(fut)

    def _submit_ready(self) -> None:
        for t in self.todo:
            if t.name in self.submitted or t.name in self.failures:
                continue
            bad = [n for n, _ in t.deps.values() if n in self.failures]
            if bad:
                self.failures[t.name] = ("skipped", f"input {bad[0]} failed")
                self.log(f"study: skipped {t.name}: input {bad[0]} failed")
                if self.bar is not None:
                    self.bar.update(1)
                continue
            if all(n in self.results for n, _ in t.deps.values()):
                self._submit(t)

    def _finished(self, fut) -> None:
        t = self.futures.pop(fut.key)
        if fut.status == "error":
            self._failed(t, fut)
        else:
            res = fut.result()
            if "busy" in res:  # computed now by another run: ask later
                if t.name not in self.announced:
                    self.announced.add(t.name)
                    self.log(
                        f"study: {t.name} is being computed by another run "
                        f"({res['busy']}); its result is taken when done"
                    )
                self.held[t.name] = (t, time.monotonic() + HELD_POLL)
                fut.release()
                return
            self._done(t, res)
        if self.bar is not None:
            self.bar.update(1)
            self.bar.set_postfix_str(t.name, refresh=False)
        fut.release()

    def _failed(self, t, fut) -> None:
        exc = fut.exception()
        msg = f"{type(exc).__name__}: {exc}"
        self.failures[t.name] = ("failed", msg)
        fdir = self.out / "failures"
        fdir.mkdir(exist_ok=True)
        tb = "".join(traceback.format_exception(type(exc), exc, fut.traceback()))
        tbf = fdir / f"{t.kind}-{t.key}.txt"
        tbf.write_text(f"{t.name}\n{tb}")
        self.log(f"study: FAILED {t.name}: {msg} (traceback: {tbf})")

    def _done(self, t, res: dict) -> None:
        self.results[t.name] = res
        if res.get("reused"):
            self.reused.append(t.name)
            if self.bar is None:
                self.log(f"study: done {t.name} by another run ({res['reused']})")
        else:
            self.computed.append(t.name)
            if self.bar is None:
                self.log(f"study: done {t.name} ({res['seconds']:.1f} s)")


def _write_json(path: Path, obj) -> None:
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:8]}.tmp")
    tmp.write_text(json.dumps(obj, indent=1))
    os.replace(tmp, path)


# ------------------------------------------------------------------ CLI
def build_parser() -> argparse.ArgumentParser:
    from openmm_gran.cli.arguments import use

    p = argparse.ArgumentParser(
        prog="python -m protocols.study",
        description="Run a study (recipes x pressures x seeds; triaxial tests, cycles, "
        "moduli, stress probes) as Dask tasks, cached in DIR; see the module "
        "documentation for the spec.",
    )
    p.add_argument("spec", metavar="SPEC.toml", help="study specification (TOML)")
    p.add_argument(
        "--out",
        required=True,
        metavar="DIR",
        help="study directory: task cache, results.csv, states/, figures/",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        help="worker processes of the LocalCluster (default: cores // threads)",
    )
    p.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="address (tcp://HOST:PORT) or scheduler file (.json) of an existing "
        "Dask cluster instead of a LocalCluster",
    )
    p.add_argument(
        "--threads",
        type=int,
        default=None,
        help="engine and BLAS threads per task (default: [study] threads, 1)",
    )
    p.add_argument(
        "--list",
        action="store_true",
        help="list the tasks, their keys and whether they are cached; run nothing",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    use(p)
    return p


def _main(args) -> int:
    if Path(args.out).exists() and not Path(args.out).is_dir():
        raise ProtocolError(
            f"--out {args.out}: is a file, not a study directory (give a "
            "new or an existing study directory)"
        )
    text = Path(args.spec).read_text() if Path(args.spec).exists() else None
    spec = load_spec(args.spec)
    if args.workers is not None and args.workers < 1:
        raise ProtocolError(f"--workers must be >= 1, got {args.workers}")
    if args.threads is not None and args.threads < 1:
        raise ProtocolError(f"--threads must be >= 1, got {args.threads}")
    if args.workers and args.scheduler:
        raise ProtocolError("--workers sizes a LocalCluster; it cannot be used with --scheduler")
    if args.list:
        from protocols.studies.tasks import check_result

        tdir = Path(args.out) / "tasks"
        for t in build_tasks(spec):
            done = check_result(tdir / t.key, t.key)[0] is not None
            print(f"{t.key}  {'cached ' if done else 'to run '} {t.name}")
        return 0
    from openmm_gran.parallel import ParallelError

    try:
        s = run_study(
            spec,
            args.out,
            args.workers,
            args.scheduler,
            args.threads,
            progress=not args.quiet,
            spec_text=text,
        )
    except ParallelError as exc:
        raise ProtocolError(str(exc)) from None
    return EXIT_TASKS_FAILED if s["failed"] or s["skipped"] else 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_cli("python -m protocols.study", _main, args)


if __name__ == "__main__":
    sys.exit(main())
