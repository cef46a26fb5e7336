"""Triaxial compression at constant lateral stress ([Roux-lectures-2] "Triaxial compression",
[Roux-review] 3.3, 5).

    python -m protocols.triaxial IN.h5 [--lateral-stress PA] --axial-strain E --out OUT.h5
        --table OUT.csv [--inertial-number I] [--platform NAME]
        [--reversals E1,E2,...] [--stops E1,E2,...] [--row-strain D] [--rrd OUT.rrd]
        [--servo-relaxation R] [--frozen-contacts] [--constant-pressure] [--fabric]
        [--perturb-amplitude A [--perturb-every K] [--perturb-kicks N] [--perturb-seed S]]
        [--resume] [--overwrite]
    python -m protocols.triaxial IN.h5 --stress-controlled --max-stress-ratio R
        [--stress-ratio-step D] [--inertial-number I] --out OUT.h5 --table OUT.csv
        [--frozen-contacts] [--fabric]
        (frictionless variant at the mean stress p of IN.h5, which --lateral-stress would
        contradict: refused; I default 1e-3)

Strain-rate controlled path (default): the sample is first brought to the isotropic
pressure σ3 = lateral stress and equilibrated if its stress differs from σ3 by more than the
stress tolerance; then the cell length along z is reduced at the constant compression rate
ε̇ = I sqrt(a σ3 / m) (Eq. 4 of [Roux-review], a and m the mean diameter and mass; I default 1e-4)
while σxx and σyy are held at σ3 by the engine's proportional-integral stress servo
(cell.Loading), their strain rates bounded by ``lateral_inertial_factor`` I (default 10 I)
and its time constant ``--servo-relaxation`` P-wave crossing times (default 0.7: on 30-150
grain samples at I = 1e-3 the mean of σlat stays within 0.1% of σ3, its row-to-row
fluctuations 0.4-0.8%, those of σxx, σyy 0.7-1.3%; 0.45 and below can oscillate, the engine
default 2 leaves fluctuations of 3-5% and a mean error up to 1.7%; bench/servo_tuning.py). The path
goes through the axial strains of ``--reversals`` (load reversals: the direction of the axial strain
rate flips there) and ends at ``--axial-strain`` E. At each strain of ``--stops`` the axial strain
rate is stopped and the sample is equilibrated at constant stress (σxx = σyy = σ3, σzz = its current
value: creep) with the engine's criteria, saved as OUT.stop-<strain>.h5 for probing, and the
loading resumes.

``--constant-pressure``: the path of [LaRagione2024] Sect. 2, uniaxial compression "keeping
the pressure constant": the lateral axes are servo-controlled to equal stresses
(3 p0 - σzz)/2, so that p = tr σ/3 stays at p0 = --lateral-stress (the consolidation
pressure): cell.Loading.constant_pressure, the same PI servo and bound, plus the isochoric
feed-forward rate -ε̇_axial/2 on the lateral axes (on the 120-grain states of the paper's
material at I = 1e-3, tests/test_constant_pressure.py, |p - p0|/p0 stays below 0.4 %;
without the feed forward it reached 2.3 % on them, 5.5 % on a 120-grain glass-bead state at
100 kPa, at the start of the path). The creep stops hold σzz and p. The table gets the columns
CP_COLUMNS (γ, Θ, q_N, q_T, k, Φ̂/Φ_iso).

``--fabric`` (either path): the table ends with the columns FABRIC_COLUMNS, c2 = <n_a²> - 1/3
and f2 of the backbone contacts (the fabric c~2 and force anisotropy f~2 of Eqs. 16 and 19 of
[Roux-review] about the axis a; the fabric parameter χ = 3<n_z²> - 1 of [Roux-lectures-1]
is 3 c2).

``--perturb-amplitude A``: at each creep stop, after the equilibration, N kicks of random
forces of magnitude A <F_N> on all grains every K steps (common.Perturbation; [Roux-lectures-2],
creep in regime II) at the same constant stress, then a new equilibration; the stop state then
carries /perturbation/creep_strain (strain during kicks and re-equilibration, per axis)
and /perturbation/table (one row per kick, common.PERTURBATION_COLUMNS).

``--frozen-contacts``: the contact list of the consolidated state is frozen for the whole
loading (Simulation.freeze_contacts: contacts may open and close again, no new contact
forms; the fixed-network response of [Roux-review] Fig. 24). The engine saves the frozen list with
the state, and a run resumed from a checkpoint continues with that list exactly (pairs open
at the checkpoint included).

Strains are relative length reductions from the initial state (compression positive):
ε_α = 1 - L_α/L_α0, eps_axial = ε_z, eps_vol = 1 - V/V0. The CSV table (one row per
``--row-strain`` of axial strain, default 1e-4, or finer) has the columns of TABLE_COLUMNS:
eps_axial, q_over_sigma3 = (σzz - σlat)/σlat with σlat = (σxx + σyy)/2 measured,
eps_vol, phi, z_star (backbone coordination, frictional rattler rule), z, x0, the stresses
(Pa), eps_x, eps_y, step, time, segment (0, 1, ... between reversals), stop (1 on rows
written at the end of a creep stop's equilibration, 2 after its perturbation and
re-equilibration).

Stress-controlled frictionless variant ([Roux-lectures-2] "Triaxial tests on frictionless spheres"):
at constant mean stress p = σ3 of the initial state, q/p is raised by ``--stress-ratio-step``
(default 0.02), with σzz = p + 2q/3 and σxx = σyy = p - q/3, and the sample equilibrated at
each step (all axes stress controlled); one row per step, q_over_sigma3 = q/σxx. The slides
write σ1 = σ2 = p - q'/2, σ3 = p + q', so their q' = 2q/3 and their steps of q'/p = 0.02 are
``--stress-ratio-step 0.03`` here; the principal stress ratio σzz/σxx is the same in both. It
checkpoints too (below): at every level boundary, inside a level between two equilibrium
tests, and on Ctrl-C/SIGTERM; ``--resume`` continues inside the level where it stopped.

A checkpoint OUT.checkpoint.h5 (state with servo integral, contact history and frozen
list, time step, initial lengths, table so far, the command's parameters) is written at the
first row boundary after every ``--checkpoint-every`` seconds (also while consolidating),
and on Ctrl-C/SIGTERM, each time through an fsynced temporary file renamed into place, so
that a kill at any instant (SIGKILL included) leaves the last complete one; ``--resume``
continues from it through the same blocks of steps and engine chunks as an uninterrupted
run, so the final state and table equal that run's (positions to round-off, ~1e-12; no row
lost or repeated). It refuses a checkpoint made with other parameters. A kill inside a
creep stop resumes from the last checkpoint before the stop.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from openmm_gran.engine.cell import Loading
from openmm_gran.files.checkpoint import (
    file_sha256,
    progress_extras,
    progress_keys,
    read_progress,
    stored,
    stored_field,
)
from openmm_gran.files.state_file import load_state, save_state

from . import common
from .common import Interrupted, ProtocolError, Tolerances

if TYPE_CHECKING:  # the annotations only
    from collections.abc import Callable, Iterable

    from openmm_gran.engine.simulation import Simulation
    from openmm_gran.state.state import State

TABLE_COLUMNS = [
    "eps_axial",
    "q_over_sigma3",
    "eps_vol",
    "phi",
    "z_star",
    "z",
    "x0",
    "sigma_xx",
    "sigma_yy",
    "sigma_zz",
    "sigma_lateral",
    "p",
    "q",
    "eps_x",
    "eps_y",
    "step",
    "time",
    "segment",
    "stop",
]
AXIS = 2


def axial_axis(dimension: int) -> int:
    """The compressed axis: z (2) for spheres, y (1) for disks (the biaxial test of
    [Roux-review] Sect. 6, whose axis "2" is the major principal direction)."""
    return 2 if int(dimension) == 3 else 1


def _controls(dimension: int, lateral: float, axial):
    """Per-axis controls: the lateral axes at the stress ``lateral``, the axial one
    ``axial`` (a (kind, value) pair)."""
    ctl = [("stress", float(lateral))] * int(dimension)
    ctl[axial_axis(dimension)] = axial
    return ctl


def strain_rate_for(state: State, lateral_stress: float, inertial_number: float) -> float:
    """ε̇ = I sqrt(a σ3/m) (1/s), a and m the mean diameter and grain mass; in 2D
    ε̇ = I sqrt(σ1/m) (σ1 in N/m, m the mass of a disk)."""
    a = 2.0 * float(state.radius.mean()) if int(state.dimension) == 3 else 1.0
    m = float(state.mass.mean())
    return float(inertial_number) * math.sqrt(a * float(lateral_stress) / m)


def stop_path(out: str | Path, strain: float) -> Path:
    out = Path(out)
    name = out.name[:-3] if out.name.endswith(".h5") else out.name
    return out.with_name(f"{name}.stop-{strain:.5f}.h5")


def _row(sim, L0, segment, stop=0, constant_pressure=False, fabric=False):
    """A table row (TABLE_COLUMNS). 2D (biaxial): axial = y, lateral = x, q/σ3 the
    q/P = (σ2 - σ1)/σ1 of [Roux-review] Sect. 6, ε_v = 1 - A/A0 = 1 - (1 - ε1)(1 - ε2),
    sigma_zz NaN, p = (σ1 + σ2)/2, eps_y = ε2 (stresses in N/m)."""
    sig = sim.stress()
    d = int(sim.dimension)
    ax = axial_axis(d)
    L = sim.lengths
    eps = 1.0 - L / L0
    ev = 1.0 - float(np.prod(L) / np.prod(L0))
    lat = float(np.mean([sig[a, a] for a in range(d) if a != ax]))
    cm = common.contact_measures(sim)
    phi = sim.state_solid_fraction()
    szz = sig[2, 2] if d == 3 else math.nan
    return (
        [
            eps[ax],
            (sig[ax, ax] - lat) / lat,
            ev,
            phi,
            cm["z_star"],
            cm["z"],
            cm["x0"],
            sig[0, 0],
            sig[1, 1],
            szz,
            lat,
            np.trace(sig) / d,
            sig[ax, ax] - lat,
            eps[0],
            eps[1],
            sim.step_count,
            sim.time,
            segment,
            stop,
        ]
        + (_cp_row(sim, L0) if constant_pressure else [])
        + (_fabric_row(sim) if fabric else [])
    )


INT_COLUMNS = ("step", "segment", "stop")

#: the columns added by --constant-pressure ([LaRagione2024] Sect. 2; strains positive in
#: compression, from the consolidated state): gamma = (ε_axial - ε_lateral)/2 and
#: theta = ε_axial + 2 ε_lateral (their γ, Θ; ε_lateral the mean of the lateral strains),
#: q_n and q_t the parts of q (= σ_axial - σ_lateral, the column q) carried by the normal
#: and the tangential contact forces (Eq. 2 split by force component; q_n + q_t = q but
#: for the kinetic stress), k = 2 Nc / N (the paper's coordination, = z) and
#: phi_hat_over_phi_iso = (Φ_axial - mean lateral Φ) / (1/d) of the fabric Φ = <n n>
#: (Eq. 3). The paper's q is (σ33 - σ11)/2, half of q.
CP_COLUMNS = ["gamma", "theta", "q_n", "q_t", "k", "phi_hat_over_phi_iso"]


#: the columns added by --fabric, over the backbone contacts (rattlers excluded, by the
#: rule of the current friction), n_a the axial component of the contact normal:
#: c2 = <n_a²> - 1/3 (c~2, Eq. 16 of [Roux-review]; <n_a²> - 1/2 for disks; the
#: fabric parameter χ = 3<n_z²> - 1 of [Roux-lectures-1] is 3 c2), f2 the force anisotropy
#: f~2 of Eq. 19 (NaN for disks, as in openmm_gran.analysis.measures.summary)
FABRIC_COLUMNS = ["c2", "f2"]


def columns_for(constant_pressure: bool, fabric: bool = False) -> list:
    """The table columns of a test: TABLE_COLUMNS, CP_COLUMNS at constant pressure, then
    FABRIC_COLUMNS with --fabric."""
    return (
        TABLE_COLUMNS
        + (CP_COLUMNS if constant_pressure else [])
        + (FABRIC_COLUMNS if fabric else [])
    )


def _fabric_row(sim) -> list:
    """The FABRIC_COLUMNS of the current contacts of ``sim`` (NaN without contacts)."""
    from openmm_gran.analysis import measures

    d = int(sim.dimension)
    ax = axial_axis(d)
    net = sim.contacts()
    _, keep = measures.backbone(
        net.pairs, len(sim.static.radius), sim.law.frictionless, dimension=d
    )
    sub = net.subset(keep)
    if not sub.n_contacts:
        return [math.nan, math.nan]
    n = np.asarray(sub.normal)
    if d == 2:
        return [float(np.mean(n[:, ax] ** 2) - 0.5), math.nan]
    c2 = measures.orientation_coefficients(n, ax)["c2"]
    return [c2, measures.force_anisotropy(n, sub.normal_force, ax)]


def _cp_row(sim, L0) -> list:
    """The CP_COLUMNS of the current state of ``sim``."""
    from openmm_gran.analysis.measures import fabric_tensor
    from openmm_gran.contact import numpy_law as cnp

    d = int(sim.dimension)
    ax = axial_axis(d)
    lat_axes = [a for a in range(d) if a != ax]
    eps = 1.0 - sim.lengths / L0
    el = float(np.mean(eps[lat_axes]))
    dyn = sim.backend.pull()
    dist = np.linalg.norm(dyn.rb, axis=1)
    nrm = dyn.rb / np.where(dist > 0, dist, 1.0)[:, None]
    fn = np.einsum("ca,ca->c", dyn.fc, nrm)[:, None] * nrm
    parts = []
    for f in (fn, dyn.fc - fn):
        s = cnp.contact_stress(f, dyn.rb, sim.volume)
        parts.append(float(s[ax, ax] - np.mean([s[a, a] for a in lat_axes])))
    c = sim.contacts()
    if len(c):
        fab = fabric_tensor(c.normal[:, :d])
        hat = (fab[ax, ax] - np.mean([fab[a, a] for a in lat_axes])) * d
    else:
        hat = math.nan
    k = 2.0 * len(c) / len(sim.static.radius)
    return [(eps[ax] - el) / 2, eps[ax] + (d - 1) * el, parts[0], parts[1], k, float(hat)]


def _saved_rows(t) -> list:
    """The rows of a table stored with a checkpoint (float array) as :func:`_row` makes
    them: the integer columns as ints, so that the CSV of a resumed run is the same text."""
    t = np.asarray(t if t is not None else np.zeros((0, len(TABLE_COLUMNS))), float)
    ints = [TABLE_COLUMNS.index(c) for c in INT_COLUMNS]
    rows = []
    for r in t.reshape(-1, t.shape[-1] if t.ndim == 2 else len(TABLE_COLUMNS)):
        row = [float(x) for x in r]
        for i in ints:
            row[i] = int(row[i])
        rows.append(row)
    return rows


SERVO_RELAXATION = 0.7


def _table_dump(rows):
    return np.asarray(rows, float).reshape(-1, len(rows[0]) if rows else len(TABLE_COLUMNS))


@dataclass
class TriaxialProgress:
    """Where a strain-controlled test is, as its checkpoint stores it: the path segment
    (reversals, then the final strain), the creep stops done, whether the sample was
    consolidated, the steps so far, the time step, the steps left of a block cut by
    Ctrl-C and the strain it started at, the reference lengths L0 and the table rows."""

    segment: int = stored(0)
    stops_done: int = stored(0)
    consolidated: bool = stored(False, missing=True)  # a file from before the field
    steps_total: int = stored(0)
    dt: float | None = stored(None, none=0.0)
    block_left: int = stored(0)
    block_eps: float = stored(0.0)
    L0: np.ndarray | None = stored(None, key="triaxial/L0")
    table: list = stored(
        key="triaxial/table", dump=_table_dump, load=_saved_rows, default_factory=list
    )
    stage: str = stored("triaxial")

    @classmethod
    def restore(cls, state: State) -> TriaxialProgress:
        """The progress stored in a checkpoint ``state`` (its keys removed)."""
        return read_progress(cls, state.extras)

    def extras(self, sim: Simulation, block_k: int, block_start: int) -> dict:
        # the steps of the running block still to do (a Ctrl-C checkpoint)
        left = int(block_k - (sim.step_count - block_start) if block_k else 0)
        return progress_extras(dataclasses.replace(self, dt=float(sim.dt), block_left=left))


#: the keys of a triaxial test's progress in its checkpoint's state extras
_PROGRESS_KEYS = progress_keys(TriaxialProgress)


@dataclass
class StressControlledProgress:
    """Where a stress-controlled test is, as its checkpoint stores it: p, the time step,
    the level in progress and the step its equilibrium tests count from (-1: not
    started), the reference lengths L0 and the table rows."""

    mean_stress: float = stored(0.0)
    dt: float | None = stored(None, none=0.0)
    level: int = stored(-1)
    anchor: int = stored(-1)
    L0: np.ndarray | None = stored(None, key="triaxial/L0")
    table: list = stored(
        key="triaxial/table", dump=_table_dump, load=_saved_rows, default_factory=list
    )
    stage: str = stored("stress-controlled")


@dataclass
class TriaxialPath:
    """The checked parameters of a strain-controlled test (the arguments of `triaxial`)."""

    sig3: float
    axial_strain: float
    inertial_number: float
    targets: list
    stops: list
    row_strain: float
    lateral_inertial_factor: float
    servo_relaxation: float
    frozen_contacts: bool
    perturbation: object
    reversals: tuple
    #: p = tr σ / d held at sig3 instead of the lateral stresses (Loading.constant_pressure)
    constant_pressure: bool = False
    #: the table gets FABRIC_COLUMNS
    fabric: bool = False

    def check(self) -> None:
        common.positive("--lateral-stress", self.sig3)
        common.positive("--inertial-number", self.inertial_number)
        common.positive("--row-strain", self.row_strain)
        if not (0 < self.axial_strain < 1):
            raise ProtocolError(f"--axial-strain must be in (0, 1), got {self.axial_strain}")
        for r in list(self.reversals) + list(self.stops):
            if not (-1 < r < 1):
                raise ProtocolError(f"strains of --reversals/--stops must lie in (-1, 1), got {r}")

    @property
    def lateral_inertial_number(self) -> float:
        return float(self.inertial_number) * float(self.lateral_inertial_factor)


class TriaxialTest:
    """One strain-controlled triaxial test run once: consolidation, the path segments
    (blocks of ``row_strain``, a table row each), creep stops, checkpoints and Ctrl-C
    (module doc)."""

    def __init__(
        self,
        path: TriaxialPath,
        options: common.RunOptions,
        checkpoint: common.Checkpoint | None = None,
        stop_out: str | Path | None = None,
        overwrite: bool = False,
        recording: common.Recording | None = None,
    ) -> None:
        self.path, self.opt = path, options
        self.checkpoint, self.stop_out, self.overwrite = checkpoint, stop_out, overwrite
        self.recording = recording
        self.stop_states: list = []
        self.in_stop = False
        self.keep_integral = False
        self.block_k, self.block_start = 0, 0
        self.n_frozen = None

    # ------------------------------------------------------------ start / resume
    def start(self, state: State, resume: bool) -> None:
        """Make the Simulation (from the checkpoint when ``resume``)."""
        if resume:
            if self.checkpoint is None:
                raise ProtocolError("--resume needs a checkpoint")
            state = self.checkpoint.load()
            self.pr = TriaxialProgress.restore(state)
            self.opt.log(
                f"resuming triaxial at segment {self.pr.segment}, "
                f"{len(self.pr.table)} rows, step {state.step}"
            )
        else:
            self.pr = TriaxialProgress(L0=state.lengths.copy())
        p = self.path
        self.rate = strain_rate_for(state, p.sig3, p.inertial_number)
        for k in _PROGRESS_KEYS:
            state.extras.pop(k, None)
        self.dim = int(state.dimension)
        self.ax = axial_axis(self.dim)
        iso = Loading.isotropic(p.sig3, max(p.lateral_inertial_number, 1e-3), dimension=self.dim)
        if p.perturbation is not None and not p.stops:
            raise ProtocolError("random perturbations are applied at creep stops: give --stops")
        # a resumed run keeps its time step
        self.sim = common.make_sim(state, self.opt.platform, iso, self.pr.dt)
        if resume:
            self.checkpoint.restore(self.sim)  # the engine data of the checkpoint, bit for bit
        common.positive("--servo-relaxation", p.servo_relaxation)
        if self.pr.consolidated:  # resumed after the consolidation: the loading continues now
            self.n_frozen = common.freeze(self.sim, p.frozen_contacts, self.opt.log)
        # The lateral stresses are held by the engine's PI servo alone (cell.Loading; its
        # integral term removes the lag while the sample dilates; no second integrator here,
        # two in series can oscillate). Time constant: servo_relaxation P-wave crossing
        # times (module doc, bench/servo_tuning.py).
        self.keep_integral = bool(resume)  # a resumed run keeps the integral term it saved
        self.resumed = bool(resume)

    def _set_axial_rate(self, axial_rate: float) -> None:
        p = self.path
        if p.constant_pressure:
            load = Loading.constant_pressure(
                p.sig3, float(axial_rate), self.ax, p.lateral_inertial_number, self.dim
            )
        else:
            ctl = _controls(self.dim, p.sig3, ("strain_rate", float(axial_rate)))
            load = Loading.mixed(ctl, p.lateral_inertial_number)
        new = dataclasses.replace(load, relaxation=float(p.servo_relaxation))
        if self.keep_integral:
            self.sim.loading = new  # servo integral restored from the checkpoint kept
            self.keep_integral = False
        else:
            self.sim.set_loading(new)

    def _extras(self):
        return self.pr.extras(self.sim, self.block_k, self.block_start)

    def _row(self, stop: int = 0) -> list:
        p = self.path
        return _row(self.sim, self.pr.L0, self.pr.segment, stop, p.constant_pressure, p.fabric)

    # ------------------------------------------------------------ running
    def run(self) -> tuple[State, list, list]:
        """Returns (final state, table rows, stop states)."""
        try:
            if not self.pr.consolidated:
                self._consolidate()
            self._load()
        except KeyboardInterrupt:
            self._interrupted()
        return self._final(), self.pr.table, self.stop_states

    def _consolidate(self):
        sim, p, o, ck = self.sim, self.path, self.opt, self.checkpoint
        err = common.stress_error(sim)
        # a run resumed while consolidating goes on consolidating (as it would have)
        if err > o.tol.stress or self.resumed:
            unit = common.stress_unit(self.dim)
            o.log(
                f"triaxial: initial stress off σ3 by {err:.2g}: isotropic equilibration "
                f"at {p.sig3:g} {unit} first"
            )
            rep, _ = common.equilibrate(
                sim,
                o.tol,
                o.max_steps,
                progress=o.progress,
                desc="consolidating",
                checkpoint=None if ck is None else (lambda s: ck(s, self._extras)),
            )
            if not rep.ok:
                raise ProtocolError(
                    f"could not equilibrate the sample at σ3 = {p.sig3:g} "
                    f"{unit} within {o.max_steps} steps ({rep})"
                )
        self.pr.consolidated = True
        self.pr.L0 = sim.lengths.copy()  # strains are counted from the consolidated state
        sim.reference_lengths = self.pr.L0.copy()
        self.n_frozen = common.freeze(sim, p.frozen_contacts, o.log)
        self.pr.table.append(self._row())

    def _load(self):
        self.block = max(1, int(math.floor(self.path.row_strain / (self.rate * self.sim.dt))))
        self.bar = self._bar() if self.opt.progress else None
        self.ticks = 0.0
        targets = self.path.targets
        try:
            while self.pr.segment < len(targets):
                self._segment(targets[self.pr.segment])
                self.pr.segment += 1
        finally:
            if self.bar is not None:
                self._close_bar()

    def _bar(self):
        from openmm_gran.reporters import progress_bar

        targets, seg, L0 = self.path.targets, self.pr.segment, self.pr.L0
        total = sum(abs(b - a) for a, b in zip([0.0] + targets[:-1], targets))
        # integer ticks of 1e-6 axial strain: rate and ETA in strain
        bar = progress_bar(int(round(total * 1e6)), desc="triaxial", unit="με", dynamic_ncols=True)
        done_before = sum(abs(b - a) for a, b in zip([0.0] + targets[:seg], targets[:seg]))
        eps_now = 1.0 - self.sim.lengths[self.ax] / L0[self.ax]
        if seg < len(targets):
            prev = 0.0 if seg == 0 else targets[seg - 1]
            done_before += abs(eps_now - prev)
        bar.update(int(round(done_before * 1e6)))
        return bar

    def _close_bar(self):
        bar = self.bar
        if self.pr.segment >= len(self.path.targets):
            # the strain ticks are rounded: the path is complete, say 100 %
            bar.update(max(0, bar.total - bar.n))
            bar.set_postfix_str(f"done: ε_a = {self.path.axial_strain:g}", refresh=False)
        else:
            bar.set_postfix_str("interrupted", refresh=False)
        bar.close()

    def _strain(self) -> float:
        return 1.0 - self.sim.lengths[self.ax] / self.pr.L0[self.ax]

    def _segment(self, target: float):
        """Strain the sample at the test's rate to ``target``, a block (one row) at a time."""
        sim, pr = self.sim, self.pr
        eps = self._strain()
        sign = 1.0 if target >= eps else -1.0
        self._set_axial_rate(sign * self.rate)
        while (target - eps) * sign > 1e-12:
            # L_z = L_z(now) exp(-sign rate t): steps to the target strain
            need = math.log((1.0 - eps) / (1.0 - target)) / (sign * self.rate * sim.dt)
            k = int(min(self.block, max(1, math.ceil(need))))
            if pr.block_left:  # the rest of a block cut by Ctrl-C/SIGTERM
                k, pr.block_left = pr.block_left, 0
                eps = pr.block_eps  # the strain where that block started
            self.block_k, self.block_start, pr.block_eps = k, sim.step_count, eps
            sim.run(k)
            self.block_k = 0
            pr.steps_total += k
            if pr.steps_total > self.opt.max_steps:
                raise ProtocolError(f"more than --max-steps {self.opt.max_steps} steps")
            new = self._strain()
            row = self._row()
            pr.table.append(row)
            self._show(row, new, eps)
            crossed = [
                s
                for s in self.path.stops[pr.stops_done :]
                if (s - eps) * sign > 0 and (s - new) * sign <= 0
            ]
            eps = new
            if crossed:
                eps = self._stop(crossed, sign)
            if self.checkpoint is not None:
                self.checkpoint(sim, self._extras)

    def _show(self, row, new: float, eps: float):
        """The progress bar (strain ticks) and the recording after a block eps -> new."""
        if self.bar is not None:
            self.ticks += abs(new - eps) * 1e6
            self.bar.update(int(self.ticks))
            self.ticks -= int(self.ticks)
            self.bar.set_postfix_str(
                f"ε_a={new:.5f} q/σ3={row[1]:.3f} εv={row[2]:.4f} z*={row[4]:.2f}", refresh=False
            )
        if self.recording is not None:
            self.recording.frame(
                self.sim,
                eps_axial=row[0],
                q_over_sigma3=row[1],
                eps_vol=row[2],
                phi=row[3],
                z_star=row[4],
            )

    def _stop(self, crossed: list, sign: float) -> float:
        """The creep stop at the last of the ``crossed`` stop strains; returns the strain."""
        sim, pr, p, o = self.sim, self.pr, self.path, self.opt
        self.in_stop = True
        pr.stops_done += len(crossed)
        st = _creep_stop(
            sim,
            p.sig3,
            o.tol,
            o.max_steps,
            o.progress,
            o.log,
            perturbation=p.perturbation,
            row=lambda flag: pr.table.append(self._row(stop=flag)),
            constant_pressure=p.constant_pressure,
        )
        eps = self._strain()
        st.extras["triaxial_stop_strain"] = float(crossed[-1])
        common.annotate(
            st,
            {
                "protocol": "triaxial creep stop",
                "lateral_stress": p.sig3,
                "stop_strain": float(crossed[-1]),
                "eps_axial": float(eps),
                "frozen_contacts": int(bool(p.frozen_contacts)),
                **(p.perturbation.as_dict() if p.perturbation else {}),
            },
        )
        self.stop_states.append(st)
        if self.stop_out is not None:
            save_state(st, stop_path(self.stop_out, crossed[-1]), overwrite=self.overwrite)
        self._set_axial_rate(sign * self.rate)
        self.in_stop = False
        return eps

    def _interrupted(self):
        ck = self.checkpoint
        if ck is not None and ck.enabled:
            if self.pr.consolidated and not self.in_stop:
                # mid-block: the block's remaining steps are recorded, so that the resumed
                # run ends this block where an uninterrupted run would
                ck(self.sim, self._extras, force=True)
                raise Interrupted(
                    f"checkpoint {ck.path} written after "
                    f"{len(self.pr.table)} rows; continue with --resume"
                ) from None
            if ck.path.exists():
                # inside a consolidation or a creep stop: the last periodic checkpoint
                # stands (an uninterrupted run's state passes through it exactly)
                raise Interrupted(
                    "interrupted inside a consolidation or creep stop; "
                    f"continue from the last checkpoint {ck.path} "
                    "with --resume"
                ) from None
        raise  # the KeyboardInterrupt being handled

    def _final(self):
        sim, p = self.sim, self.path
        final = common.sim_state(sim)
        params = {
            "protocol": "triaxial",
            "lateral_stress": p.sig3,
            "axial_strain": float(p.axial_strain),
            "inertial_number": float(p.inertial_number),
            "strain_rate": self.rate,
            "lateral_inertial_number": p.lateral_inertial_number,
            "reversals": list(p.reversals) or None,
            "stops": p.stops or None,
            "row_strain": float(p.row_strain),
            "dt": sim.dt,
            "servo_relaxation": float(p.servo_relaxation),
            "frozen_contacts": int(bool(p.frozen_contacts)),
            "frozen_count": self.n_frozen,
        }
        if p.constant_pressure:
            params["constant_pressure"] = 1
        if p.perturbation is not None:
            params.update(p.perturbation.as_dict())
        common.annotate(final, params, inertial_number=float(p.inertial_number))
        final.extras["triaxial/L0"] = self.pr.L0
        return final


def triaxial(
    state: State,
    lateral_stress: float,
    axial_strain: float,
    *,
    inertial_number: float = 1e-4,
    platform: str = "auto",
    reversals: Iterable[float] = (),
    stops: Iterable[float] = (),
    row_strain: float = 1e-4,
    lateral_inertial_factor: float = 10.0,
    servo_relaxation: float = SERVO_RELAXATION,
    frozen_contacts: bool = False,
    perturbation: common.Perturbation | None = None,
    tol: Tolerances | None = None,
    max_steps: int = 50_000_000,
    progress: bool = False,
    checkpoint: common.Checkpoint | None = None,
    resume: bool = False,
    stop_out: str | Path | None = None,
    overwrite: bool = False,
    recording: common.Recording | None = None,
    log: Callable[[str], None] | None = None,
    constant_pressure: bool = False,
    fabric: bool = False,
) -> tuple[State, list, list]:
    """Strain-rate controlled triaxial compression (module doc): a `TriaxialTest`.

    ``state``: initial State (ignored when resuming from ``checkpoint``); ``stop_out``:
    output path from which the creep-stop files are named (None: stop states not saved);
    ``frozen_contacts``: freeze the contact list of the consolidated state for the whole
    loading (creep stops included); ``perturbation``: random force perturbations applied
    at each creep stop (common.Perturbation, module doc); ``constant_pressure``: the mean
    stress p = tr σ / d is held at ``lateral_stress`` instead of the lateral stresses
    (module doc, --constant-pressure; rows of ``columns_for(True)``); ``fabric``: the rows
    end with FABRIC_COLUMNS (``columns_for(constant_pressure, True)``).
    Returns (final state, table rows, list of stop states).
    """
    path = TriaxialPath(
        lateral_stress,
        axial_strain,
        inertial_number,
        [],
        list(stops),
        row_strain,
        lateral_inertial_factor,
        servo_relaxation,
        frozen_contacts,
        perturbation,
        tuple(reversals),
        bool(constant_pressure),
        bool(fabric),
    )
    path.check()
    path.sig3 = float(lateral_stress)
    path.targets = [float(r) for r in reversals] + [float(axial_strain)]
    path.stops = sorted(float(s) for s in stops)
    options = common.RunOptions(
        platform, tol or Tolerances(), max_steps, 500, progress, log or (lambda s: None)
    )
    test = TriaxialTest(path, options, checkpoint, stop_out, overwrite, recording)
    test.start(state, resume)
    return test.run()


def _creep_stop(
    sim, sig3, tol, max_steps, progress, log, perturbation=None, row=None, constant_pressure=False
):
    """Equilibrate at constant stress (σxx = σyy = σ3, σzz its current value; with
    ``constant_pressure`` the lateral stresses at (d σ3 - σzz)/(d - 1), so that p = σ3), a
    table row (stop = 1); with a perturbation, then the random kicks at the same constant
    stress, a new equilibration and a second row (stop = 2). Returns the final state."""
    sig = np.diag(sim.stress())
    d = int(sim.dimension)
    ax = axial_axis(d)
    szz = float(max(sig[ax], 1e-6 * sig3))
    lat = (d * sig3 - szz) / (d - 1) if constant_pressure else sig3
    if not lat > 0:
        raise ProtocolError(
            f"creep stop at constant pressure {sig3:g}: the axial stress "
            f"{szz:g} leaves no positive lateral stress"
        )
    sim.set_loading(Loading.mixed(_controls(d, lat, ("stress", szz)), max_inertial_number=1e-3))
    rep, steps = common.equilibrate(sim, tol, max_steps, progress=progress, desc="creep stop")
    log(
        f"triaxial: creep stop at σ{'zz' if ax == 2 else 'yy'}={szz:.4g} "
        f"{common.stress_unit(sim.dimension)}: "
        f"{'equilibrium' if rep.ok else 'NOT equilibrated'} after {steps} steps"
    )
    if row is not None:
        row(1)
    extras = {}
    if perturbation is not None:
        L_before = sim.lengths
        prow = common.perturb(sim, perturbation)
        rep, steps = common.equilibrate(
            sim, tol, max_steps, progress=progress, desc="after perturbation"
        )
        creep = 1.0 - sim.lengths / L_before
        log(
            f"triaxial: {perturbation.kicks} random kicks (amplitude "
            f"{perturbation.amplitude:g} <F_N>) then {steps} steps: creep ε_z = "
            f"{creep[ax]:.3g}, ε_v = {1 - np.prod(1 - creep):.3g}; "
            f"{'equilibrium' if rep.ok else 'NOT equilibrated'}"
        )
        extras = {"perturbation/creep_strain": creep, "perturbation/table": np.asarray(prow, float)}
        if row is not None:
            row(2)
    st = common.sim_state(sim)
    st.extras["equilibrated"] = int(rep.ok)
    st.extras.update(extras)
    return st


def stress_controlled(
    state: State,
    max_stress_ratio: float,
    *,
    step: float = 0.02,
    platform: str = "auto",
    tol: Tolerances | None = None,
    max_steps: int = 50_000_000,
    inertial_number: float = 1e-3,
    frozen_contacts: bool = False,
    progress: bool = False,
    checkpoint: common.Checkpoint | None = None,
    resume: bool = False,
    log: Callable[[str], None] | None = None,
    fabric: bool = False,
) -> tuple[State, list]:
    """Frictionless stress-controlled triaxial test of [Roux-lectures-2]: q/p raised by ``step`` at
    constant p (the initial mean stress), equilibrium at each step. Rows of TABLE_COLUMNS
    (segment = step index, stop = 1 if equilibrium was reached). ``frozen_contacts``:
    freeze the contact list of the initial state; ``fabric``: the rows end with
    FABRIC_COLUMNS. Returns (state, rows).

    ``checkpoint`` (common.Checkpoint): written at every level boundary and, inside a
    level, every ``checkpoint.interval`` seconds between two equilibrium tests, and on
    Ctrl-C/SIGTERM (then Interrupted is raised); it holds the engine snapshot, the rows so
    far, p, L0, the time step and the level in progress with the step its equilibrium
    tests count from (common.equilibrate's anchor). ``resume``: continue from it (``state``
    ignored) through the same steps as an uninterrupted run: same rows and final state, bit
    for bit on a deterministic platform (Numba with one thread)."""
    tol = tol or Tolerances()
    log = log or (lambda s: None)
    common.positive("--max-stress-ratio", max_stress_ratio)
    common.positive("--stress-ratio-step", step)
    if resume:
        sim, pr, dim = _stress_controlled_resume(checkpoint, platform, step, inertial_number, log)
    else:
        sim, pr, dim = _stress_controlled_start(state, platform)
    n_frozen = common.freeze(sim, frozen_contacts, log)
    levels = _StressLevels(sim, pr, dim, step, inertial_number, checkpoint, log)
    levels.fabric = bool(fabric)
    levels.run(max_stress_ratio, tol, max_steps, progress)
    final = common.sim_state(sim)
    common.annotate(
        final,
        {
            "protocol": "triaxial stress-controlled",
            "mean_stress": pr.mean_stress,
            "stress_ratio_step": step,
            "max_stress_ratio": float(max_stress_ratio),
            "frozen_contacts": int(bool(frozen_contacts)),
            "frozen_count": n_frozen,
        },
        inertial_number=inertial_number,
    )
    return final, pr.table


def _stress_controlled_start(state, platform):
    """(Simulation, progress, dimension) of a new stress-controlled test: p is the
    state's mean stress, the lengths its reference lengths."""
    dim = int(state.dimension)
    sim = common.make_sim(state, platform, Loading.fixed(dim))
    p = float(np.trace(sim.stress()) / dim)
    if not p > 0:
        raise ProtocolError("the initial state carries no stress (p <= 0)")
    return sim, StressControlledProgress(mean_stress=p, L0=sim.lengths.copy()), dim


def _stress_controlled_resume(checkpoint, platform, step: float, inertial_number: float, log):
    """(Simulation, progress, dimension) of a stress-controlled test continued from its
    checkpoint, bit for bit."""
    if checkpoint is None:
        raise ProtocolError("--resume needs a checkpoint")
    state = checkpoint.load()
    if str(stored_field(state.extras, "stage", "")) != "stress-controlled":
        raise ProtocolError(f"{checkpoint.path}: not a checkpoint of a stress-controlled test")
    pr = read_progress(StressControlledProgress, state.extras)
    dim, done = int(state.dimension), len(pr.table)
    sim = common.make_sim(
        state, platform, _level_loading(dim, pr.mean_stress, done * step, inertial_number), pr.dt
    )
    checkpoint.restore(sim)  # the engine data of the checkpoint, bit for bit
    log(
        f"resuming the stress-controlled test at q/p = {done * step:.2f} "
        f"({done} levels done, step {sim.step_count})"
    )
    return sim, pr, dim


class _StressLevels:
    """The levels q/p = k step of a stress-controlled test, each equilibrated, a table row
    each, checkpointed at the level boundaries, periodically and on Ctrl-C."""

    def __init__(self, sim, pr, dim, step, inertial_number, checkpoint, log):
        self.sim, self.pr, self.dim, self.step = sim, pr, dim, step
        self.inertial_number, self.checkpoint, self.log = inertial_number, checkpoint, log
        self.fabric = False  # the rows end with FABRIC_COLUMNS

    def _progress(self):
        return dataclasses.replace(self.pr, dt=float(self.sim.dt))

    def _periodic(self, s):
        if self.checkpoint is not None:
            self.checkpoint(s, self._progress)

    def run(self, max_stress_ratio, tol, max_steps, progress) -> None:
        rows, ck = self.pr.table, self.checkpoint
        n = int(math.floor(max_stress_ratio / self.step + 1e-9))
        # a level without equilibrium ends the test (a run stopped just after it)
        ended = bool(rows) and not int(rows[-1][TABLE_COLUMNS.index("stop")])
        try:
            for k in range(len(rows), -1 if ended else n + 1):
                if not self._level(k, tol, max_steps, progress):
                    self.log("no equilibrium: the sample fails at this stress ratio; stopping")
                    break
        except KeyboardInterrupt:
            if ck is not None and ck.enabled:
                ck(self.sim, self._progress, force=True)
                raise Interrupted(
                    f"checkpoint {ck.path} written at q/p = "
                    f"{len(rows) * self.step:.2f} ({len(rows)} levels done); "
                    "continue with the same command and --resume"
                ) from None
            raise

    def _level(self, k, tol, max_steps, progress) -> bool:
        """Equilibrate level k and add its row; whether it reached equilibrium."""
        sim, pr = self.sim, self.pr
        if not (pr.level == k and pr.anchor >= 0):
            # a new level (a resumed one inside it keeps its loading and servo integral)
            sim.set_loading(
                _level_loading(self.dim, pr.mean_stress, k * self.step, self.inertial_number)
            )
            pr.level, pr.anchor = k, int(sim.step_count)
        rep, steps = common.equilibrate(
            sim,
            tol,
            max_steps,
            progress=progress,
            desc=f"q/p={k * self.step:.2f}",
            checkpoint=self._periodic,
            anchor=pr.anchor,
        )
        self.log(
            f"q/p = {k * self.step:.2f}: "
            f"{'equilibrium' if rep.ok else 'NOT equilibrated'} after {steps} steps"
        )
        pr.table.append(_row(sim, pr.L0, k, stop=int(rep.ok), fabric=self.fabric))
        pr.level, pr.anchor = k + 1, -1
        if self.checkpoint is not None:
            self.checkpoint(sim, self._progress, force=True)  # a level boundary
        return bool(rep.ok)


def _level_loading(dim: int, p: float, ratio: float, inertial_number: float) -> Loading:
    """All axes stress controlled: q = ratio p = σ_axial - σ_lateral at constant
    p = trace/d."""
    q = ratio * p
    return Loading.mixed(
        _controls(dim, p - q / dim, ("stress", p + (dim - 1) * q / dim)), inertial_number
    )


# ------------------------------------------------------------------ CLI
def _add_path_options(p) -> None:
    """The input, the lateral stress, the loading path (strain or stress), the outputs."""
    p.add_argument("input", metavar="IN.h5", help="initial state file (openmm-gran/state)")
    p.add_argument(
        "--lateral-stress",
        type=float,
        default=None,
        metavar="SIGMA3",
        help="σxx = σyy, the confining stress (Pa; default 1e5 Pa for a 3D "
        "state); a 2D state (disks) needs it, in N/m: the biaxial test's "
        "σ1, no default",
    )
    path = p.add_mutually_exclusive_group(required=True)
    path.add_argument(
        "--axial-strain",
        type=float,
        default=None,
        metavar="E",
        help="final axial strain E (relative length reduction, -, compression "
        "positive); required unless --stress-controlled",
    )
    path.add_argument(
        "--stress-controlled",
        action="store_true",
        help="instead of --axial-strain: the frictionless variant of "
        "[Roux-lectures-2], q/p raised stepwise at constant p (needs "
        "--max-stress-ratio)",
    )
    p.add_argument("--out", required=True, help="final state (HDF5)")
    p.add_argument("--table", required=True, help="CSV table")


def _add_stop_and_servo_options(p) -> None:
    """Reversals, creep stops, rows, the lateral servo, constant pressure, stress-ratio steps."""
    p.add_argument(
        "--reversals",
        default=None,
        help="comma-separated axial strains where the loading direction flips",
    )
    p.add_argument(
        "--stops",
        default=None,
        help="comma-separated axial strains of creep stops (equilibration at "
        "constant stress, state saved as OUT.stop-STRAIN.h5)",
    )
    p.add_argument(
        "--row-strain",
        type=float,
        default=1e-4,
        help="axial strain between two rows of the table (default 1e-4)",
    )
    p.add_argument(
        "--lateral-inertial-factor",
        type=float,
        default=10.0,
        help="bound on the lateral strain rates, in units of the axial one",
    )
    p.add_argument(
        "--servo-relaxation",
        type=float,
        default=SERVO_RELAXATION,
        help="time constant of the lateral stress servo (the engine's PI "
        "servo) in P-wave crossing times, default %(default)s (engine "
        "default 2; 0.45 and below oscillate on small samples)",
    )
    p.add_argument(
        "--constant-pressure",
        action="store_true",
        help="hold the mean stress p = tr σ/3 at --lateral-stress (the "
        "consolidation pressure) instead of the lateral stresses: the "
        "lateral axes are servo-controlled to equal stresses "
        "(3p - σzz)/2 ([LaRagione2024]); adds the table columns gamma, "
        "theta, q_n, q_t, k, phi_hat_over_phi_iso",
    )
    p.add_argument(
        "--fabric",
        action="store_true",
        help="add the table columns c2 = <n_a²> - 1/3 and f2 (fabric and force "
        "anisotropy of the backbone contacts about the axis a, Eqs. 16 and 19 of "
        "[Roux-review]; χ = 3<n_z²> - 1 = 3 c2)",
    )
    common.add_frozen_argument(p)
    p.add_argument(
        "--max-stress-ratio", type=float, default=None, help="with --stress-controlled: last q/p"
    )
    p.add_argument(
        "--stress-ratio-step",
        type=float,
        default=0.02,
        help="with --stress-controlled: increment of q/p between two equilibria (-)",
    )


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m protocols.triaxial",
        description="Triaxial compression along z at constant lateral stress (strain-rate "
        "controlled), writing the final state and a CSV table.",
    )
    _add_path_options(p)
    _add_stop_and_servo_options(p)
    common.add_perturbation_arguments(p, "at each creep stop (--stops), after its equilibration")
    common.add_plot_argument(p, "the table (q/σ3, ε_v, Φ, z* against ε_a)")
    common.add_common_arguments(p, INERTIAL_NUMBER)
    for a in p._actions:  # its default depends on the path (inertial_number_default)
        if a.dest == "inertial_number":
            a.default = None
            a.help = (
                f"bound on the inertial number I (-) (default {INERTIAL_NUMBER:g}; "
                f"{INERTIAL_NUMBER_STRESS_CONTROLLED:g} with --stress-controlled)"
            )
    return p


#: --inertial-number of the strain-controlled test and of --stress-controlled when not given
INERTIAL_NUMBER = 1e-4
INERTIAL_NUMBER_STRESS_CONTROLLED = 1e-3


def check_stress_controlled_options(args: argparse.Namespace) -> None:
    """What --stress-controlled takes: --inertial-number (default 1e-3, the bound of every
    level's equilibration), not --lateral-stress (the test holds the state's mean stress
    p), nor the options of the strain path. Fills in the default of --inertial-number."""
    if args.inertial_number is None:
        args.inertial_number = (
            INERTIAL_NUMBER_STRESS_CONTROLLED if args.stress_controlled else INERTIAL_NUMBER
        )
    common.positive("--inertial-number", args.inertial_number)
    if not args.stress_controlled:
        return
    if args.lateral_stress is not None:
        raise ProtocolError(
            "--lateral-stress does not apply to --stress-controlled, which "
            "raises q/p at the constant mean stress p of the input state; "
            "leave it out"
        )
    if args.max_stress_ratio is None:
        raise ProtocolError("--stress-controlled needs --max-stress-ratio")
    if args.constant_pressure:
        raise ProtocolError(
            "--constant-pressure is a strain-controlled path: give "
            "--axial-strain, not --stress-controlled"
        )
    if args.perturb_amplitude is not None:
        raise ProtocolError(
            "--perturb-amplitude applies to the creep stops of the "
            "strain-controlled test, not to --stress-controlled"
        )


#: --lateral-stress of a 3D state when not given (Pa); a 2D state has no default
LATERAL_STRESS_3D = 1e5


def lateral_stress_default(
    value: float | None, dimension: int, stress_controlled: bool = False
) -> float | None:
    """--lateral-stress as given, else LATERAL_STRESS_3D (Pa) for a 3D state; a 2D state
    must be given one (N/m: a default in Pa would confine disks at P ~ 10 N/m by 1e5 N/m
    and crush them). --stress-controlled does not use it (it keeps the state's p)."""
    if value is not None or stress_controlled:
        return value
    if int(dimension) == 2:
        raise ProtocolError(
            "give --lateral-stress in N/m for a 2D state (disks: stresses "
            "are forces per unit length; the default 1e5 is in Pa, for "
            "spheres)"
        )
    return LATERAL_STRESS_3D


def plot_title(
    path: str | Path, dimension: int, lateral_stress: float | None, stress_controlled: bool = False
) -> str:
    """Title of the --plot figure: the test, the input file and the confining stress in
    its unit (Pa, N/m for the biaxial test of disks, whose confining stress is σ1)."""
    name = "biaxial" if int(dimension) == 2 else "triaxial"
    if stress_controlled:
        return f"stress-controlled {name} test: {Path(path).name}"
    return (
        f"{name}: {Path(path).name}, {'σ1' if int(dimension) == 2 else 'σ3'} = "
        f"{lateral_stress:g} {common.stress_unit(dimension)}"
    )


def _checkpoint_params(args, tol, reversals, stops) -> dict:
    """The parameters a checkpoint must share with the command that resumes it."""
    p = {
        "input_sha256": file_sha256(args.input),
        "lateral_stress": args.lateral_stress,
        "axial_strain": args.axial_strain,
        "inertial_number": args.inertial_number,
        "reversals": reversals or None,
        "stops": stops or None,
        "row_strain": args.row_strain,
        "lateral_inertial_factor": args.lateral_inertial_factor,
        "servo_relaxation": args.servo_relaxation,
        "frozen_contacts": bool(args.frozen_contacts),
        "stress_tol": tol.stress,
        "force_tol": tol.force,
        "kinetic_tol": tol.kinetic,
    }
    pert = common.perturbation_from_args(args)
    if pert is not None:
        p.update(pert.as_dict())
    if args.constant_pressure:
        p.update(constant_pressure=1)
    if args.fabric:
        p.update(fabric=1)
    if args.stress_controlled:
        p.update(
            stress_controlled=1,
            max_stress_ratio=args.max_stress_ratio,
            stress_ratio_step=args.stress_ratio_step,
        )
    return p


def _run_path(args, state, tol, reversals, stops, ck, log):
    """The stress-controlled path or the triaxial test of the arguments: (final state, rows)."""
    if args.stress_controlled:
        final, rows = stress_controlled(
            state,
            args.max_stress_ratio,
            step=args.stress_ratio_step,
            platform=args.platform,
            tol=tol,
            max_steps=args.max_steps,
            inertial_number=args.inertial_number,
            frozen_contacts=args.frozen_contacts,
            progress=not args.quiet,
            checkpoint=ck,
            resume=args.resume,
            log=log,
            fabric=args.fabric,
        )
    else:
        if args.axial_strain is None:
            raise ProtocolError("--axial-strain is required")
        rec = common.Recording(args.rrd, overwrite=args.overwrite)
        try:
            final, rows, _ = triaxial(
                state,
                args.lateral_stress,
                args.axial_strain,
                inertial_number=args.inertial_number,
                platform=args.platform,
                reversals=reversals,
                stops=stops,
                row_strain=args.row_strain,
                lateral_inertial_factor=args.lateral_inertial_factor,
                servo_relaxation=args.servo_relaxation,
                frozen_contacts=args.frozen_contacts,
                perturbation=common.perturbation_from_args(args),
                tol=tol,
                max_steps=args.max_steps,
                progress=not args.quiet,
                checkpoint=ck,
                resume=args.resume,
                stop_out=args.out,
                overwrite=args.overwrite,
                recording=rec,
                log=log,
                constant_pressure=args.constant_pressure,
                fabric=args.fabric,
            )
        finally:
            rec.close()
    return final, rows


def _write_outputs(args, state, final, rows, ck) -> int:
    """The final state, the table, the plot; the checkpoint removed; the summary line printed."""
    save_state(final, args.out, overwrite=args.overwrite)
    cols = columns_for(args.constant_pressure, args.fabric)
    common.write_csv(args.table, cols, rows, args.overwrite)
    dim = int(state.dimension)
    common.write_plot(
        args.plot,
        cols,
        rows,
        args.overwrite,
        title=plot_title(args.input, dim, args.lateral_stress, args.stress_controlled),
        dimension=dim,
    )
    ck.remove()
    t = np.asarray(rows, float)
    k = int(np.argmax(t[:, 1]))
    print(
        f"triaxial: {len(rows)} rows; peak q/σ3 = {t[k, 1]:.4f} at ε_a = {t[k, 0]:.4f}; "
        f"final ε_a = {t[-1, 0]:.4f}, ε_v = {t[-1, 2]:.4f}, Φ = {t[-1, 3]:.4f}, "
        f"z* = {t[-1, 4]:.3f}"
    )
    return 0


def _main(args) -> int:
    tol = common.tolerances(args)
    reversals = common.parse_floats(args.reversals, "--reversals")
    stops = common.parse_floats(args.stops, "--stops")
    check_stress_controlled_options(args)
    if not Path(args.input).exists():
        raise FileNotFoundError(f"{args.input}: no such file")
    # the state first: its dimension decides the default of --lateral-stress, which the
    # checkpoint parameters record
    state = load_state(args.input)
    args.lateral_stress = lateral_stress_default(
        args.lateral_stress, state.dimension, args.stress_controlled
    )
    common.positive("--lateral-stress", args.lateral_stress)
    ck = common.Checkpoint(
        args.out,
        args.checkpoint_every,
        enabled=args.checkpoint_every > 0,
        params=_checkpoint_params(args, tol, reversals, stops),
    )
    outs = [args.out, args.table, args.rrd, args.plot] + [stop_path(args.out, s) for s in stops]
    if Path(args.input).resolve() in [Path(o).resolve() for o in outs if o]:
        raise ProtocolError(f"{args.input}: the input cannot also be an output")
    args.resume = common.check_outputs(outs, args.overwrite, args.resume, ck)
    log = lambda s: print(s, file=sys.stderr)  # noqa: E731
    final, rows = _run_path(args, state, tol, reversals, stops, ck, log)
    return _write_outputs(args, state, final, rows, ck)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return common.run_cli("python -m protocols.triaxial", _main, args)


if __name__ == "__main__":
    sys.exit(main())
