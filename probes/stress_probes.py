"""Directional stress probes, static elastoplastic version ([Roux-review] Sect. 6, Eqs. 37-38;
[Roux-lectures-1] "elastoplastic contact stiffness"; issue 3 "Directional stress probes" (a)).

From an equilibrated state, a stress increment dsigma is applied to the pinned network with
the 6 strain DOFs free (stress control): K(dU) U = F with F zero on the grain DOFs and
V dsigma (Voigt) on the strain DOFs (H = G^T maps forces to V sigma conjugate to gamma).
K(dU) = G^T Kc(dU) G uses the elastoplastic contact stiffness of
:func:`probes.stiffness.contact_stiffness`: a contact at the Coulomb limit whose trial
increment loads it (K_T dU_t1 - mu K_N dU_n > 0, t1 = F_T/|F_T|) slides, dF_t1 = mu dF_N.
The rate problem (the frozen network, the status of each candidate contact unknown) is a
linear complementarity problem (LCP). Candidates: the backbone contacts at the Coulomb limit.
Each has a slip rate lambda_c >= 0 along s t1, dF_t1 = K_T (dU_t1 - s lambda_c) (the other
rows elastic), and the trial criterion c_c(U) = s K_T dU_t1 - mu K_N dU_n; the rate
conditions are w_c = K_T lambda_c - c_c >= 0 (d|F_T| <= mu dF_N), lambda_c >= 0,
lambda_c w_c = 0: an elastic contact (lambda = 0) has c <= 0, a sliding one (lambda > 0)
has c = K_T lambda > 0 and d|F_T| = mu dF_N, the t1-row (s mu K_N, 0[, 0]) of
:func:`probes.stiffness.contact_stiffness`. With the elastic stiffness K_e and
W = G_t1^T diag(s K_T) (the load of unit slips), equilibrium is K_e U = F + W lambda, so
U = K_e^-1 (F + W lambda) and, scaled by K_T, w = q + M lambda with
q = -A K_e^-1 F / K_T, M = (diag(K_T) - A K_e^-1 W) / K_T, A the criterion rows
(candidates x free DOFs). M is small and dense (candidates x candidates), built once per
network with the elastic factorisation (solvers.BorderedLU) and shared by all directions;
each direction costs one elastic solve, one LCP and one solve for U. The LCP is solved by
Lemke's complementary pivoting with the lexicographic ratio test
(:func:`probes.solvers.lemke`): the path visits each basis at most once among finitely
many, so it terminates (the former fixed-point iteration on the sliding set could cycle,
issue 26), and it ends either on a solution (exact to round-off; equilibrium
K(status) U = F and the Coulomb conditions are checked afresh on U, relative tolerance
``rtol``) or on a secondary ray. Because sliding is not associated (the plastic flow along
t1 differs from the normal of the cone), M is not symmetric and need not be a P-matrix: the
LCP may have several solutions (Lemke returns one) or none. No solution happens when a
contact's sliding destabilises the frozen network, e.g. M_cc < 0 (det K with c alone
sliding is negative): in a stop state of the laragione-004-small study (seed 2, stop 5) a
3-coordinated grain whose contact slides has a negative-stiffness mode, and in half of the
directions no status satisfies equilibrium and Coulomb (checked by enumerating all
2^13 statuses). On a ray, two other covering vectors are tried; then the fallback holds the
contact with the largest component of the ray stuck (elastic), removes it from the
candidates and solves again, one contact at a time (at most the number of candidates, and
with none left the response is elastic, so it terminates). Held contacts are reported
per direction (``held``, ``held_contacts``: network contact indices, ``held_criterion``:
their largest trial criterion relative to the largest one, i.e. how far the held status is
from the Coulomb conditions) and per campaign (``fallback_directions``); the command line
prints a note, and ``strict`` (``--strict``) makes it a SolveError naming the state and the
direction. Other outputs: ``status_iterations`` (Lemke pivots), ``covering_vectors``,
``relative_residual``, ``coulomb_violation`` (the largest violation over the contacts free
to slide, relative to the largest trial criterion).

The response is positively homogeneous of degree 1 in dsigma (the status depends on the
direction only), so static probes need one amplitude per direction; the amplitude only
scales the output (``amplitude``, Pa).

Directions: in the plane of the axial principal stress (axis ``axis``, default z) and the two
equal lateral ones (the Rendulic plane), dsigma_axial = cos(alpha), dsigma_lateral (each) =
sin(alpha)/sqrt(2), times the amplitude; the strain is given in the same plane
(deps_axial, (deps_l1 + deps_l2)/sqrt(2)). Outputs per direction: strain increment (Voigt,
engineering, compression positive), elastic part M^E dsigma (M^E = C^-1 of the elastic
network), plastic remainder, number of sliding contacts, normalised second-order work
W2 = dsigma : deps / (|dsigma| |deps|). Campaign outputs: the flow direction (mean unit
plastic strain in the plane), and the plastic modulus E^P with the normal xi of Eq. 38,
fitted by least squares ||deps^P|| = xi.dsigma / E^P over the directions with plastic strain.

:class:`StressProbe` (the static elastoplastic increment) holds in 2D as well (disks,
``net.dimension == 2``): 3 strain DOFs (e11, e22, 2e12), rows (n, t = e_z x n) per contact,
the sliding criterion s K_T dU_t - mu K_N dU_n > 0 with F_T = s |F_T| t
(:func:`probes.stiffness.slip_sign`), stress increments (dsigma11, dsigma22, dsigma12) in
N/m, M^E 3x3 (``shear_free=False``: the 2x2 normal block). The static campaign
(:func:`directions`, :func:`probe_campaign`, the command line) takes disks too: directions in
the (sigma11, sigma22) plane, dsigma = amplitude (cos alpha, sin alpha, 0) (N/m), the plane
coordinates (axial, lateral) = (22, 11) as in the biaxial test. The dynamic probes of disks
are protocols.probe_study_2d.

Dynamic probes (issue 3 (b), :func:`dynamic_campaign`): the state is equilibrated at fixed
cell by the engine, then for each direction and each amplitude (relative to p) the normal
stresses are servo-controlled (Loading.mixed, ("stress", sigma0 + dsigma) per axis) and the
sample re-equilibrated (Simulation.equilibrate, stress within 2e-3 |dsigma| of the targets,
force ratio 1e-4, kinetic ratio 1e-10); the strain (Simulation.strain, compression positive)
is the response. The cell is orthorhombic: shear strains stay zero and the shear stresses
change freely, so the elastic part is M^E dsigma with M^E the mixed-control compliance
(inverse of the normal block of C; :class:`StressProbe` with ``shear_free=False``), and the
full C^-1 applied to the 6 measured stress components must reproduce the strain in the
elastic regime (reported as ``compliance_deviation``). The static elastoplastic answer under
the same mixed control is reported alongside (``static_strain``). Each (direction,
amplitude) run is independent; ``workers`` spreads them over the worker processes of a
Dask cluster (:mod:`openmm_gran.parallel`, the layer of :mod:`protocols.study`).

Command line: ``python -m probes.stress_probes STATE.h5 --json [--directions 16]
[--amplitude PA] [--axis 2] [--workers N] [--scheduler ADDRESS] [--rrd FILE [--overwrite]]``;
dynamic: ``--dynamic [--amplitudes 1e-4,1e-3] [--platform Numba] [--max-steps 60000]``.
``--workers`` splits the directions (dynamic: the direction x amplitude runs) over
independent processes; ``--rrd`` records the envelopes and W2 diagrams
(:mod:`probes._rerun`).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp

from .network import ProbeNetwork, pin
from .rigidity import rigidity_matrix
from .solvers import BorderedLU, SolveError
from .stiffness import (
    contact_stiffness,
    rows_per_contact,
    sliding_contacts,
    slip_sign,
)

if TYPE_CHECKING:  # the annotations only
    from collections.abc import Iterable
    from typing import Any

    from openmm_gran.state.state import State


def _answer_checks(A, U, U0, F, K, lp, lam, free, cand, rtol, where):
    """The checks of the answer of the rate problem (StressProbe.solve): the relative residual
    and the Coulomb violation (SolveError past rtol), the criteria crit and their scale ref."""
    res = float(np.linalg.norm(K @ U - F) / max(np.linalg.norm(F), 1e-300))
    # the Coulomb rate conditions, evaluated afresh on U: elastic candidates have a
    # non-positive trial criterion, sliding ones a non-negative slip equal to it / K_T
    crit = A @ U if len(cand) else np.zeros(0)
    ref = max(np.abs(crit).max(initial=0.0), np.abs(A @ U0).max(initial=0.0), 1e-300)
    slip = lp["kt"] * lam
    el = np.zeros(len(cand), bool)
    el[free] = lam[free] == 0
    cv = max(
        np.max(crit[el], initial=0.0) / ref,
        np.max(np.abs(crit - slip)[lam > 0], initial=0.0) / ref,
    )
    if res > rtol or cv > rtol:
        raise SolveError(
            f"stress probe{where}: the answer of the rate problem fails its "
            f"checks (relative residual {res:.2g}, Coulomb violation "
            f"{cv:.2g}; tolerance {rtol:g}): ill-conditioned network"
        )
    return res, cv, crit, ref


def _lcp_with_fallback(lemke, net, M, q, cand, maxit, strict, where):
    """Lemke on the LCP of the candidates; on a secondary ray hold the contact of the largest
    ray component stuck and solve again (SolveError instead with strict): the last answer,
    its covering vectors, the free and held candidates, the pivots."""
    free = np.arange(len(cand))
    held = []
    pivots = 0
    while True:
        r, covering = lemke(M[np.ix_(free, free)], q[free], maxit)
        pivots += r["pivots"]
        if r["status"] == "solution":
            break
        if strict:
            bad = np.flatnonzero(net.active)[cand[M.diagonal() <= 0]]
            unstable = f"{len(bad)} contact(s) {bad[:5].tolist()}"
            raise SolveError(
                f"stress probe{where}: no quasi-static response: the rate problem (LCP "
                f"of {len(cand)} contacts at the Coulomb limit) has no solution found, "
                f"Lemke's method ends on a secondary ray with {covering} covering "
                f"vectors ({unstable} whose sliding alone is unstable, "
                "M_cc <= 0): a local instability or a limit state"
            )
        j = int(free[np.argmax(r["ray_z"])])
        held.append(j)
        free = free[free != j]
    return r, covering, free, held, pivots


class StressProbe:
    """The pinned network with free strain, ready for stress increments."""

    def __init__(self, net: ProbeNetwork, shear_free: bool = True):
        self.net = net
        self.shear_free = bool(shear_free)
        self.pinning = pin(net, strain=True)
        lay = self.pinning.layout
        G = rigidity_matrix(net, lay)
        basis = self.pinning.basis
        self.n_strain = lay.n_strain  # 6, or 3 in 2D
        n_shear = lay.n_strain - lay.dimension  # 3, or 1 in 2D
        ns = lay.n_strain if shear_free else lay.dimension
        if not shear_free:
            # the shear strain DOFs (the last columns) held at zero: the mixed control
            # of an orthorhombic cell (normal stresses prescribed, no shear strain)
            basis = sp.csr_matrix(basis)[:, : basis.shape[1] - n_shear]
        self.Gf = sp.csr_matrix(G @ basis)
        self.Ke = sp.csc_matrix(self.Gf.T @ contact_stiffness(net) @ self.Gf)
        self.sc = self.pinning.strain_cols[:ns]
        try:
            # the strain columns are dense: grain DOFs by sparse LU, strain by their Schur
            # complement (solvers.BorderedLU), which is V times the moduli C of this control
            self.lu = BorderedLU(self.Ke, self.sc)
        except RuntimeError as exc:
            raise SolveError(f"elastic stiffness is singular ({exc})") from exc
        from .moduli import zero_modes

        k = zero_modes(self.lu.schur)
        if k:
            raise SolveError(
                f"the network is floppy: its moduli C have {k} zero mode(s) "
                f"under this control ({'all' if shear_free else 'normal'} "
                "stresses prescribed), so a stress increment has no elastic "
                "response (a frictionless network below isostaticity?)"
            )
        self.candidates = int(sliding_contacts(net)[net.active].sum())
        # elastic compliance M^E = C^-1 from 6 (2D: 3) stress solves (shear fixed: the
        # normal block of the mixed-control compliance, zero elsewhere)
        n = self.Ke.shape[0]
        F = np.zeros((n, ns))
        F[self.sc, np.arange(ns)] = net.volume
        self.ME = np.zeros((self.n_strain, self.n_strain))
        self.ME[:ns, :ns] = self.lu.solve(F)[self.sc]

    def _rate_problem(self):
        """The LCP of the sliding status, set up once per network (module doc, "The rate
        problem"): candidate contacts c (G's row order), slip sign s, W (free DOFs x
        candidates: the load of a unit slip at each), the criterion rows A (candidates x free
        DOFs: c(U) = s K_T dU_t1 - mu K_N dU_n), the scale K_T of each row, and
        M = diag(K_T) - A K_e^-1 W scaled by it. K_e^-1 W by the elastic factorisation,
        in blocks of 256 columns (only M, candidates x candidates, is kept)."""
        if getattr(self, "_lcp", None) is not None:
            return self._lcp
        net = self.net
        sel = net.active
        cand = np.flatnonzero(sliding_contacts(net)[sel])
        m = rows_per_contact(net)
        kn, kt = net.kn[sel][cand], net.kt[sel][cand]
        s = slip_sign(net)[cand]
        if len(cand):
            Gt = sp.csr_matrix(self.Gf[m * cand + 1])
            Gn = sp.csr_matrix(self.Gf[m * cand])
        else:
            Gt = Gn = sp.csr_matrix((0, self.Gf.shape[1]))
        W = sp.csc_matrix(Gt.T @ sp.diags(s * kt))
        A = sp.csr_matrix(sp.diags(s * kt) @ Gt - net.friction * sp.diags(kn) @ Gn)
        scale = np.where(kt > 0, kt, kn)
        nc = len(cand)
        M = np.zeros((nc, nc))
        for b in range(0, nc, 256):
            cols = slice(b, min(nc, b + 256))
            Y = self.lu.solve(W[:, cols].toarray())
            M[:, cols] = -(A @ Y)
        M[np.arange(nc), np.arange(nc)] += kt
        M /= scale[:, None]
        self._lcp = dict(cand=cand, W=W, A=A, scale=scale, M=M, kt=kt)
        return self._lcp

    @staticmethod
    def _lemke(M, q, maxit):
        """Lemke with the covering vector 1, then (on a secondary ray) two other positive
        ones (deterministic): another path may reach a solution when M is not
        copositive-plus. Returns (lemke's dict, covering vectors tried)."""
        from .solvers import lemke

        r = lemke(M, q, max_pivots=maxit)
        rng = np.random.default_rng(len(q))
        tried = 1
        while r["status"] == "ray" and tried < 3:
            tried += 1
            r = lemke(M, q, d=rng.uniform(0.5, 2.0, len(q)), max_pivots=maxit)
        return r, tried

    def solve(
        self,
        dsigma_voigt: np.ndarray,
        maxit: int | None = None,
        rtol: float = 1e-8,
        return_increment: bool = False,
        label: str | None = None,
        strict: bool = False,
    ) -> dict:
        """Increment for one stress increment (Voigt, Pa; N/m in 2D): the rate problem of the
        module doc as an LCP in the slips of the candidate contacts, solved by Lemke's
        complementary pivoting (:func:`probes.solvers.lemke`), which terminates (no
        cycling). When the LCP has no solution found (a secondary ray with 3 covering
        vectors: no quasi-static response), the fallback of the module doc holds the contact
        of the largest ray component stuck and solves again, one contact at a time (at most
        the number of candidates, so it terminates); ``strict`` makes that a SolveError
        instead. ``maxit``: most pivots per Lemke run (default that of lemke); ``rtol``:
        tolerance of the checks of the answer (relative residual of K(status) U = F, and
        Coulomb conditions of the contacts free to slide relative to the largest trial
        criterion). With ``return_increment`` the free-DOF vector U is returned under
        "increment" (not JSON). ``label`` (e.g. the state file and the direction) names the
        probe in errors."""
        net = self.net
        n = self.Ke.shape[0]
        ds = np.asarray(dsigma_voigt, float)
        F = np.zeros(n)
        F[self.sc] = net.volume * ds[: len(self.sc)]
        U0 = self.lu.solve(F)
        lp = self._rate_problem()
        cand, A, scale, M = lp["cand"], lp["A"], lp["scale"], lp["M"]
        where = f" ({label})" if label else ""
        q = -(A @ U0) / scale if len(cand) else np.zeros(0)
        r, covering, free, held, pivots = _lcp_with_fallback(
            self._lemke, net, M, q, cand, maxit, strict, where
        )
        lam = np.zeros(len(cand))
        lam[free] = np.maximum(r["z"], 0.0)
        U = self.lu.solve(F + lp["W"] @ lam) if lam.any() else U0
        plastic = frozenset(cand[lam > 0].tolist())
        Kc = _plastic_stiffness(net, plastic)
        K = self.Gf.T @ Kc @ self.Gf
        res, cv, crit, ref = _answer_checks(A, U, U0, F, K, lp, lam, free, cand, rtol, where)
        deps = np.zeros(self.n_strain)
        deps[: len(self.sc)] = U[self.sc]
        de_el = self.ME @ ds
        backbone = np.flatnonzero(net.active)
        out = dict(
            strain=deps.tolist(),
            elastic_strain=de_el.tolist(),
            plastic_strain=(deps - de_el).tolist(),
            sliding=len(plastic),
            status_iterations=int(pivots),
            covering_vectors=covering,
            relative_residual=res,
            coulomb_violation=float(cv),
            held=len(held),
            held_contacts=[int(backbone[cand[j]]) for j in held],
            held_criterion=float(np.max(crit[held], initial=0.0) / ref),
        )
        if return_increment:
            out["increment"] = U
        return out


def _plastic_stiffness(net: ProbeNetwork, plastic) -> sp.csr_matrix:
    """Contact stiffness with the given backbone contacts sliding (t1 row (s mu K_N, 0[, 0]))."""
    sel = net.active
    nc = int(sel.sum())
    d = np.zeros((nc, rows_per_contact(net)))
    pc = np.array(sorted(plastic), int)
    if len(pc):
        # a relative displacement that loads exactly these contacts (criterion > 0)
        d[pc, 1] = slip_sign(net)[pc]
        d[pc, 0] = 0.0
    K = contact_stiffness(net, dU=d.ravel())
    return sp.csr_matrix(K)


def _tensor_dot(s, e):
    """sigma : eps for Voigt stress and engineering Voigt strain."""
    return float(np.dot(s, e))


def directions(count: int, axis: int = 2, dimension: int = 3) -> np.ndarray:
    """(count, 6) unit stress increments in the Rendulic plane around ``axis``
    (dsigma_axial = cos alpha, each lateral sin alpha/sqrt(2)); for disks
    (``dimension`` 2) (count, 3) increments (dsigma11, dsigma22, dsigma12) =
    (cos alpha, sin alpha, 0) in the (sigma1, sigma2) plane of [Roux-review] Fig. 27 (as in
    protocols.probe_study_2d; ``axis`` unused)."""
    al = 2 * np.pi * np.arange(count) / count
    if int(dimension) == 2:
        out = np.zeros((count, 3))
        out[:, 0] = np.cos(al)
        out[:, 1] = np.sin(al)
        return out
    lat = [a for a in range(3) if a != axis]
    out = np.zeros((count, 6))
    out[:, axis] = np.cos(al)
    out[:, lat] = (np.sin(al) / np.sqrt(2))[:, None]
    return out


def _in_plane(v, axis: int, dimension: int) -> list:
    """(axial, lateral) coordinates of a Voigt vector in the probes' plane: 3D (v_axis,
    (v_l1 + v_l2)/sqrt(2)); disks (v_22, v_11) (axial y, lateral x, as the biaxial test)."""
    if int(dimension) == 2:
        return [float(v[1]), float(v[0])]
    lat = [a for a in range(3) if a != axis]
    return [float(v[axis]), float((v[lat[0]] + v[lat[1]]) / np.sqrt(2))]


def _direction_label(label, k, count) -> str:
    """'STATE, direction k (alpha = ... deg)' for messages."""
    d = f"direction {k} (alpha = {360.0 * k / count:g} deg)"
    return f"{label}, {d}" if label else d


def probe_campaign(
    net: ProbeNetwork,
    count: int = 16,
    amplitude: float = 100.0,
    axis: int = 2,
    probe: StressProbe | None = None,
    solved: dict | None = None,
    label: str | None = None,
    strict: bool = False,
) -> dict:
    """All ``count`` directions (:func:`directions`), stress increments of magnitude
    ``amplitude`` (Pa; N/m for disks; compression positive); ``solved`` (direction index -> result
    of StressProbe.solve, e.g. from worker processes) skips those solves. ``label`` (the state file)
    and the direction name the probe in errors; ``strict``: no fallback (StressProbe.solve).
    ``fallback_directions`` lists the directions where the fallback held contacts."""
    t0 = time.perf_counter()
    probe = probe or StressProbe(net)
    dim = int(net.dimension)
    rows = []
    for k, d in enumerate(directions(count, axis, dim)):
        ds = amplitude * d
        r = (
            dict(solved[k])
            if solved and k in solved
            else probe.solve(ds, label=_direction_label(label, k, count), strict=strict)
        )
        e = np.array(r["strain"])
        ep = np.array(r["plastic_strain"])
        r["alpha_deg"] = 360.0 * k / count
        r["stress_increment"] = ds.tolist()
        r["strain_plane"] = _in_plane(e, axis, dim)
        r["plastic_plane"] = _in_plane(ep, axis, dim)
        r["stress_plane"] = _in_plane(ds, axis, dim)
        r["strain_direction_deg"] = float(np.degrees(np.arctan2(*r["strain_plane"])) % 360.0)
        w2 = _tensor_dot(ds, e)
        r["second_order_work"] = w2
        r["normalized_second_order_work"] = w2 / (np.linalg.norm(ds) * np.linalg.norm(e) + 1e-300)
        rows.append(r)
    out = dict(
        probes=rows,
        amplitude=amplitude,
        axis=axis if dim == 3 else None,
        dimension=dim,
        n_directions=count,
        fallback_directions=[k for k, r in enumerate(rows) if r.get("held")],
        sliding_candidates=probe.candidates,
        elastic_compliance=probe.ME.tolist(),
    )
    out.update(plastic_fit(rows))
    out["seconds"] = time.perf_counter() - t0
    return out


def plastic_fit(rows: list[dict], tol: float = 1e-6) -> dict:
    """Flow direction and E^P (Pa; N/m for disks), xi of Eq. 38 (module doc) from the
    probes' ``rows``; a probe counts as plastic when its plastic strain exceeds ``tol`` (-)
    times the largest strain of the rows."""
    ds = np.array([r["stress_increment"] for r in rows])
    ep = np.array([r["plastic_strain"] for r in rows])
    e = np.array([r["strain"] for r in rows])
    mag = np.linalg.norm(ep, axis=1)
    on = mag > tol * np.linalg.norm(e, axis=1).max()
    out = dict(plastic_directions=int(on.sum()))
    if on.sum() >= 2:
        u = ep[on] / mag[on, None]
        flow = u.mean(0)
        out["flow_direction"] = (flow / np.linalg.norm(flow)).tolist()
        g, *_ = np.linalg.lstsq(ds[on], mag[on], rcond=None)
        out["plastic_modulus"] = float(1.0 / np.linalg.norm(g))
        out["xi"] = (g / np.linalg.norm(g)).tolist()
    return out


# ---------------------------------------------------------------------------------------
# (b) dynamic probes through the engine
# ---------------------------------------------------------------------------------------
def _voigt(t) -> np.ndarray:
    t = np.asarray(t, float)
    return np.array([t[0, 0], t[1, 1], t[2, 2], t[1, 2], t[0, 2], t[0, 1]])


def equilibrated_state(
    state: State,
    platform: str = "Numba",
    max_steps: int = 50000,
    force_tol: float = 1e-4,
    kinetic_tol: float = 1e-10,
    check_every: int = 500,
) -> tuple[State, dict]:
    """Run ``state`` at fixed cell until equilibrium (force_tol, kinetic_tol dimensionless,
    as in Simulation.equilibrium; at most ``max_steps`` steps, checked every
    ``check_every``); return (the equilibrated State, the equilibrium report as a
    dict). The dynamic probes all start from this state."""
    from dataclasses import asdict

    from openmm_gran.engine.simulation import Simulation

    sim = Simulation(state.copy(), platform=platform)
    rep = sim.equilibrate(
        max_steps, force_tol=force_tol, kinetic_tol=kinetic_tol, check_every=check_every
    )
    if not rep.ok:
        raise SolveError(
            f"the initial state did not equilibrate at fixed cell within "
            f"{max_steps} steps (force ratio {rep.max_force_ratio:.3g}, "
            f"kinetic ratio {rep.kinetic_ratio:.3g})"
        )
    return sim.state(), asdict(rep)


def dynamic_response(
    state: State,
    dsigma: np.ndarray,
    platform: str = "Numba",
    max_steps: int = 60000,
    stress_tol: float = 2e-3,
    force_tol: float = 1e-4,
    kinetic_tol: float = 1e-10,
    check_every: int = 500,
    max_inertial_number: float = 1e-3,
) -> dict:
    """Strain response of the engine to the normal stress increment ``dsigma`` (3 or 6
    Voigt components, Pa, compression positive; shear components are ignored: the cell is
    orthorhombic, its shear strain stays zero) applied to the equilibrated ``state``: each
    axis servo-controlled (Loading.mixed, ("stress", sigma0 + dsigma)) and re-equilibrated
    until every normal stress is within ``stress_tol * |dsigma|`` of its target and the
    force and kinetic criteria hold. Returns the strain increment (Voigt, engineering,
    compression positive; shear 0), the stress increment reached (6 components: the shear
    stresses change freely), the steps and the equilibrium report."""
    from openmm_gran.engine.cell import Loading
    from openmm_gran.engine.simulation import Simulation

    t0 = time.perf_counter()
    ds = np.zeros(3)
    ds[:] = np.asarray(dsigma, float)[:3]
    sim = Simulation(state.copy(), platform=platform)
    s0 = _voigt(sim.stress())
    e0 = sim.strain.copy()
    target = s0[:3] + ds
    if np.any(target <= 0):
        raise SolveError(
            f"stress increment {ds.tolist()} Pa leaves a non-positive target "
            f"stress {target.tolist()} (no tension)"
        )
    sim.set_loading(Loading.mixed([("stress", v) for v in target], max_inertial_number))
    rel = stress_tol * float(np.linalg.norm(ds)) / float(np.max(target))
    rep = sim.equilibrate(
        max_steps,
        stress_tol=max(rel, 1e-12),
        force_tol=force_tol,
        kinetic_tol=kinetic_tol,
        check_every=check_every,
    )
    de = np.zeros(6)
    de[:3] = sim.strain - e0
    dsig = _voigt(sim.stress()) - s0
    return dict(
        strain=de.tolist(),
        stress_increment=dsig.tolist(),
        target_increment=ds.tolist(),
        converged=bool(rep.ok),
        steps=int(rep.step - state.step),
        stress_error=rep.stress_error,
        max_force_ratio=rep.max_force_ratio,
        kinetic_ratio=rep.kinetic_ratio,
        seconds=time.perf_counter() - t0,
    )


def _dynamic_worker(args):
    from openmm_gran.parallel import limit_threads

    limit_threads(1)  # one engine thread per Dask worker (openmm_gran.parallel)
    state, tasks, kw = args
    return [(key, dynamic_response(state, ds, **kw)) for key, ds in tasks]


def _embed(plane, axis, lat) -> np.ndarray:
    """Rendulic-plane pair (axial, lateral) -> 6-vector with equal lateral components."""
    v = np.zeros(6)
    v[axis] = plane[0]
    v[lat] = plane[1] / np.sqrt(2)
    return v


def _plane(v, axis, lat):
    return [float(v[axis]), float((v[lat[0]] + v[lat[1]]) / np.sqrt(2))]


def dynamic_campaign(
    state: State,
    count: int = 16,
    amplitudes: Iterable[float] = (1e-4,),
    axis: int = 2,
    workers: int = 1,
    equilibrate: bool = True,
    static: bool = True,
    tangential: str | None = None,
    scheduler: str | None = None,
    **kw: Any,
) -> dict:
    """Dynamic directional stress probes (issue 3 (b)): from the state equilibrated at fixed
    cell, for each of ``count`` directions of :func:`directions` and each relative amplitude
    a (stress increment a * p * direction, p the mean stress), :func:`dynamic_response`;
    the (direction, amplitude) runs are independent and are spread over ``workers``
    Dask worker processes (a LocalCluster, or the cluster at ``scheduler``;
    :mod:`openmm_gran.parallel`, one engine thread each; results do not depend on the
    split).

    Per probe: the strain and the stress increment reached; the elastic part
    M^E dsigma with M^E the compliance of the elastic network of the equilibrated state under
    the same mixed control (normal stresses, no shear strain), the plastic remainder and its
    relative size; the full-compliance check C^-1 dsigma (6 measured stress components,
    including the shear stresses the fixed cell picks up: equal to the DEM strain in the
    elastic regime); with ``static`` the static elastoplastic answer of :class:`StressProbe`
    (same mixed control) to the reached increment; strain and stress in the Rendulic plane,
    the strain direction (degrees, [LaRagione2024] convention: deps_axial = rho sin, lateral plane
    component = rho cos) and the normalised second-order work dsigma.deps/(|dsigma||deps|).
    Per amplitude: the response envelope (strain plane points over the directions), the flow
    direction and the plastic modulus E^P of Eq. 38 (:func:`plastic_fit`, directions whose
    plastic remainder exceeds ``plastic_tol`` of their strain)."""
    from .network import contact_network

    t0 = time.perf_counter()
    plastic_tol = kw.pop("plastic_tol", 0.02)
    eq_kw = {k: kw[k] for k in ("platform",) if k in kw}
    if equilibrate:
        state, eq = equilibrated_state(state, **eq_kw)
    else:
        eq = None
    net = contact_network(state, tangential)
    p = float(np.trace(net.stress()) / 3)
    elastic = StressProbe(net, shear_free=False)
    full = StressProbe(net, shear_free=True)
    dirs = directions(count, axis)
    amps = [float(a) for a in amplitudes]
    tasks = [((k, ia), a * p * dirs[k]) for ia, a in enumerate(amps) for k in range(count)]
    done = _dynamic_runs(state, tasks, kw, workers, scheduler)
    lat = [a for a in range(3) if a != axis]
    campaigns = []
    for ia, a in enumerate(amps):
        rows = [
            _dynamic_row(dict(done[(k, ia)]), 360.0 * k / count, elastic, full, static, axis, lat)
            for k in range(count)
        ]
        campaigns.append(_dynamic_summary(rows, a, p, axis, lat, plastic_tol))
    return dict(
        mode="dynamic",
        axis=axis,
        n_directions=count,
        pressure=p,
        workers=workers,
        initial_equilibrium=eq,
        campaigns=campaigns,
        elastic_compliance_mixed=elastic.ME[:3, :3].tolist(),
        elastic_compliance=full.ME.tolist(),
        plastic_tol=plastic_tol,
        sliding_candidates=full.candidates,
        seconds=time.perf_counter() - t0,
    )


def _dynamic_runs(state, tasks, kw, workers: int, scheduler) -> dict:
    """{key: dynamic_response} of the (key, dsigma) ``tasks``, split over ``workers``
    Dask worker processes (or the cluster at ``scheduler``) when asked."""
    if workers > 1 or scheduler:
        from openmm_gran.parallel import map_tasks

        n = max(1, workers)
        chunks = [tasks[w::n] for w in range(n)]
        parts = map_tasks(
            _dynamic_worker,
            [(state, c, kw) for c in chunks if c],
            workers=None if scheduler else n,
            scheduler=scheduler,
        )
        return dict(kv for part in parts for kv in part)
    return dict(_dynamic_worker((state, tasks, kw)))


def _dynamic_row(r, alpha, elastic, full, static, axis, lat) -> dict:
    """One dynamic probe's row (dynamic_campaign doc): elastic and plastic parts, the
    full-compliance check, the static answer, the Rendulic-plane values and W2."""
    e = np.array(r["strain"])
    dsig = np.array(r["stress_increment"])
    dsn = np.zeros(6)
    dsn[:3] = dsig[:3]
    de_el = elastic.ME @ dsn
    r["alpha_deg"] = alpha
    r["elastic_strain"] = de_el.tolist()
    r["plastic_strain"] = (e - de_el).tolist()
    r["plastic_fraction"] = float(np.linalg.norm(e - de_el) / max(np.linalg.norm(de_el), 1e-300))
    ce = full.ME @ dsig
    r["compliance_strain"] = ce.tolist()
    r["compliance_deviation"] = float(np.linalg.norm(e - ce) / max(np.linalg.norm(ce), 1e-300))
    if static:
        st = elastic.solve(dsn)
        r["static_strain"] = st["strain"]
        r["static_sliding"] = st["sliding"]
        r["static_deviation"] = float(
            np.linalg.norm(e - np.array(st["strain"])) / max(np.linalg.norm(st["strain"]), 1e-300)
        )
    r["strain_plane"] = _plane(e, axis, lat)
    r["stress_plane"] = _plane(dsig, axis, lat)
    r["plastic_plane"] = _plane(e - de_el, axis, lat)
    ax_, la_ = r["strain_plane"]
    r["strain_direction_deg"] = float(np.degrees(np.arctan2(ax_, la_)) % 360.0)
    w2 = float(np.dot(dsig[:3], e[:3]))  # shear strain is zero
    r["second_order_work"] = w2
    r["normalized_second_order_work"] = w2 / (np.linalg.norm(dsig[:3]) * np.linalg.norm(e) + 1e-300)
    return r


def _dynamic_summary(rows, a, p, axis, lat, plastic_tol) -> dict:
    """The campaign of one relative amplitude ``a`` (dynamic_campaign doc)."""
    c = dict(
        relative_amplitude=a,
        amplitude=a * p,
        probes=rows,
        envelope=[r["strain_plane"] for r in rows],
        max_plastic_fraction=max(r["plastic_fraction"] for r in rows),
        max_compliance_deviation=max(r["compliance_deviation"] for r in rows),
        all_converged=all(r["converged"] for r in rows),
    )
    # the fit uses the reached increments projected on the probing plane (the servo's
    # tiny lateral differences would otherwise make the least squares ill-conditioned)
    fit_rows = [
        dict(r, stress_increment=_embed(r["stress_plane"], axis, lat).tolist())
        for r in rows
        if r["plastic_fraction"] > plastic_tol
    ]
    c["plastic_directions"] = len(fit_rows)
    if len(fit_rows) >= 2:
        f = plastic_fit(fit_rows, tol=0.0)
        f.pop("plastic_directions", None)
        c.update(f)
    return c


def _worker(args):
    from openmm_gran.parallel import limit_threads

    limit_threads(1)
    path, tangential, count, amplitude, axis, idx, strict = args
    from ._load import load_state
    from .network import contact_network

    net = contact_network(load_state(path), tangential)
    probe = StressProbe(net)
    res = []
    dirs = directions(count, axis, net.dimension)
    for k in idx:
        d = dirs[k]
        res.append(
            (k, probe.solve(amplitude * d, label=_direction_label(path, k, count), strict=strict))
        )
    return res


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``python -m probes.stress_probes`` (module doc)."""
    ap = argparse.ArgumentParser(
        prog="python -m probes.stress_probes",
        description="Directional stress probes: static elastoplastic "
        "(default) or dynamic through the engine "
        "(--dynamic)",
    )
    ap.add_argument("state", help="state file (openmm-gran/state HDF5)")
    ap.add_argument(
        "--json", action="store_true", help="print one JSON object (keys: docs/OUTPUTS.md)"
    )
    ap.add_argument(
        "--directions",
        type=int,
        default=16,
        help="number of stress-increment directions in the Rendulic plane",
    )
    ap.add_argument(
        "--amplitude",
        type=float,
        default=100.0,
        help="static probes: magnitude of the stress increments (Pa; N/m "
        "for a 2D state; the static probes are linear, it only scales "
        "the strains)",
    )
    ap.add_argument(
        "--dynamic", action="store_true", help="apply the increments with the engine's stress servo"
    )
    ap.add_argument(
        "--amplitudes",
        default="1e-4,1e-3",
        help="dynamic probes: comma-separated amplitudes relative to the pressure p (-)",
    )
    ap.add_argument("--platform", default="Numba", help="dynamic probes: engine platform")
    ap.add_argument(
        "--max-steps",
        type=int,
        default=60000,
        help="dynamic probes: most steps to re-equilibrate one probe",
    )
    ap.add_argument(
        "--axis",
        type=int,
        default=None,
        choices=[0, 1, 2],
        help="axial direction of the Rendulic plane (0 = x, 1 = y, 2 = z; "
        "default z). Disks: not used, the directions span the "
        "(sigma11, sigma22) plane",
    )
    ap.add_argument(
        "--tangential",
        choices=["mindlin", "none"],
        default=None,
        help="tangential contact stiffness: mindlin (K_T of the contact law) or "
        "none (central forces only); default: the state's contact model",
    )
    ap.add_argument(
        "--workers",
        type=int,
        default=1,
        help="Dask worker processes (a LocalCluster, one thread each) over "
        "which the probes are spread",
    )
    ap.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="address (tcp://HOST:PORT) or scheduler file of an existing Dask "
        "cluster to run the probes on (shared file system for the state)",
    )
    ap.add_argument(
        "--strict",
        action="store_true",
        help="static probes: a direction without quasi-static response is an "
        "error instead of the fallback that holds contacts stuck",
    )
    ap.add_argument("--rrd", help="write the envelopes and W2 diagrams to this rerun file")
    ap.add_argument("--overwrite", action="store_true", help="replace an existing --rrd file")
    return ap


def _checked_state(args):
    """The state of the command, after the one-line checks of the options (module doc)."""
    from ._load import ProbeInputError, load_state

    if args.directions < 1:
        raise ProbeInputError(f"--directions must be >= 1, got {args.directions}")
    if args.workers < 1:
        raise ProbeInputError(f"--workers must be >= 1, got {args.workers}")
    if args.rrd:
        if Path(args.rrd).exists() and not args.overwrite:
            raise ProbeInputError(
                f"{args.rrd}: file exists; refusing to replace it (pass --overwrite)"
            )
    state = load_state(args.state)
    if int(getattr(state, "dimension", 3)) == 2:
        if args.axis is not None:
            raise ProbeInputError(
                "--axis: the probes of a 2D state span the "
                "(sigma11, sigma22) plane; there is no axis to choose"
            )
        if args.dynamic:
            raise ProbeInputError(
                "--dynamic: the dynamic probes of disks are the study "
                "of python -m protocols.probe_study_2d"
            )
    if args.axis is None:
        args.axis = 2
    return state


def _dynamic_command(args, state) -> dict:
    from ._load import ProbeInputError, require_backbone
    from .network import contact_network

    try:
        amps = [float(x) for x in args.amplitudes.split(",")]
    except ValueError as exc:
        raise ProbeInputError(f"--amplitudes: {exc}") from exc
    if not amps or min(amps) <= 0 or not all(np.isfinite(amps)):
        raise ProbeInputError(f"--amplitudes must be positive, got {args.amplitudes}")
    net = contact_network(state, args.tangential)
    require_backbone(net, args.state)
    return dynamic_campaign(
        state,
        args.directions,
        amps,
        args.axis,
        args.workers,
        tangential=args.tangential,
        platform=args.platform,
        max_steps=args.max_steps,
        scheduler=args.scheduler,
    )


def _static_command(args, state) -> dict:
    from ._load import require_backbone
    from .network import contact_network

    net = contact_network(state, args.tangential)
    require_backbone(net, args.state)
    if args.workers > 1 or args.scheduler:
        from openmm_gran.parallel import map_tasks

        chunks = [list(range(w, args.directions, args.workers)) for w in range(args.workers)]
        parts = map_tasks(
            _worker,
            [
                (
                    str(Path(args.state).resolve()),
                    args.tangential,
                    args.directions,
                    args.amplitude,
                    args.axis,
                    c,
                    args.strict,
                )
                for c in chunks
                if c
            ],
            workers=None if args.scheduler else args.workers,
            scheduler=args.scheduler,
        )
        done = dict(kv for part in parts for kv in part)
        out = probe_campaign(net, args.directions, args.amplitude, args.axis, solved=done)
    else:
        out = probe_campaign(
            net, args.directions, args.amplitude, args.axis, label=args.state, strict=args.strict
        )
    out["mode"] = "static"
    fb = out["fallback_directions"]
    if fb:
        held = sorted({c for k in fb for c in out["probes"][k]["held_contacts"]})
        angles = ", ".join(f"{360.0 * k / args.directions:g}" for k in fb)
        print(
            f"probes.stress_probes: note: {args.state}: no quasi-static response found in "
            f"{len(fb)} of {args.directions} directions (alpha = {angles} deg); "
            f"contacts {held} held stuck there (fallback, docs/PROBES.md; "
            "--strict makes it an error)",
            file=sys.stderr,
        )
    return out


def _print_summary(args, out) -> None:
    if args.json:
        print(json.dumps(out))
    elif args.dynamic:
        for c in out["campaigns"]:
            w = [r["normalized_second_order_work"] for r in c["probes"]]
            print(
                f"amplitude {c['relative_amplitude']:g} p: min normalised W2 = {min(w):.4g}, "
                f"largest plastic fraction {c['max_plastic_fraction']:.3g}, deviation "
                f"from C^-1 {c['max_compliance_deviation']:.3g}, plastic in "
                f"{c['plastic_directions']}"
            )
    else:
        w = [r["normalized_second_order_work"] for r in out["probes"]]
        print(
            f"{args.directions} directions, min normalised W2 = {min(w):.4g}, "
            f"plastic in {out['plastic_directions']}"
        )


def main(argv: list[str] | None = None) -> int:
    from openmm_gran.cli.arguments import use
    from openmm_gran.parallel import ParallelError

    from ._load import ProbeInputError

    ap = build_parser()
    use(ap)
    args = ap.parse_args(argv)
    try:
        state = _checked_state(args)
        out = _dynamic_command(args, state) if args.dynamic else _static_command(args, state)
        out["file"] = args.state
        out["workers"] = args.workers
        if args.scheduler:
            out["scheduler"] = args.scheduler
        if args.rrd:
            from ._rerun import record_probes

            record_probes(args.rrd, out, overwrite=args.overwrite)
            out["rrd"] = args.rrd
    except (ProbeInputError, SolveError, FileExistsError, ParallelError) as exc:
        print(f"probes.stress_probes: error: {exc}", file=sys.stderr)
        return 2
    _print_summary(args, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
