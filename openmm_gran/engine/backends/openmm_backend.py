"""The OpenMM backend: the time step of docs/ENGINE.md with OpenMM custom forces and a
CustomIntegrator, so that it runs unchanged on the CUDA, OpenCL, CPU and Reference platforms.

Layout of the OpenMM System (see docs/OPENMM_NOTES.md for the measured facts
this design rests on):

* particles 0..N-1: the grains. Their Context positions are *reference-frame* coordinates
  X = x / lam, lam = L / L0 per axis (L0 = cell lengths at the last `push`), held in the
  context parameters ``lx, ly, lz``. The affine flow of the cell is then exact and free
  (X does not change), the drift is X += dt v / lam, and a branch vector is
  r = lam∘(X_j - X_i + img∘L0) (img∘L0 is a per-bond parameter). Velocities are the real
  fluctuating velocities v (m/s), masses the grain masses (kg): OpenMM evaluates the
  integrator expressions numerically, so SI numbers go through unchanged.
* particles N..2N-1: one rotation helper Om_i per grain, mass I_i, velocity ω_i; its position
  is the rotation increment ψ_i = dt ω_i of the step (set by the drift), so that the gradient
  of the "apply" energy, linear in it, is the torque.
* particles 2N..3N-1: one helper U_i per grain (mass 1) holding umax (neighbour list, below).
* four helper particles per candidate pair (mass 1), each holding three numbers as its
  position: F and R carry the history (Fc and Rb of the last step) between steps and the
  scratch of the step within it; N = n and Q = (h, h_o, |S|) are scratch.
* fixed grains and their Om have mass 0: OpenMM's integrator skips massless particles, so
  they never move and cost nothing there; their forces are still computed.

Gated reads. Every pass reads its input coordinates through floor(x 2^600) 2^-600, which
is x bit for bit (see `_gated`) but has derivative 0 for Lepton: the energy E_g = -Σ value·T
of a pass then has no derivative expression with respect to its inputs (they compile to 0),
its force on an output particle T is exactly the value, and a pass may write into a particle
it reads. Lepton still expands ';'-definitions into trees, and its compile time grows faster
than the expanded size (measured, CPU time: force pass 3,264 nodes 0.76 s; geometry and
kinematics merged into one pass 18,528 nodes 8.1 s; kinematics computing n and h itself
from the grains instead of reading N, Q 14,409 nodes 4.5 s; > 10 min for the whole law), so
the update is cut where the expanded trees stay small. Force groups (ENGINE.md notation),
written particles in brackets:

1. geometry (i, j, R, F, N, Q) -> [N] n, [Q] (h, h_o, 0), [F] S = Fc - (Fc·n_o) n_o; in the
   same group the umax bonds (i, U_i) -> [U] max(U, |lam∘(X - X_build)|);
2. kinematics (i, j, Om_i, Om_j, F, R, N, Q) -> [R] Δ, [F] S + φ×S, [Q] (h, h_o, |S|);
3. rotation (F, N, Q) -> [F] S' (projection, magnitude, the sub-model's rescale);
4. force (i, j, F, R, N, Q) -> [F] Fc_new (normal, damping, trial, Coulomb, cohesion),
   [R] r;
5. apply (i, j, Om_i, Om_j, F, R): n and h from R = r by the geometry's formulas (the same
   numbers as pass 1), E = -Fc·(X_j - X_i + img∘L0) + l_i ψ_i·(n×Fc) + l_j ψ_j·(n×Fc),
   linear in the raw X and ψ: force +Fc on j, -Fc on i, the torques on Om.
Without friction, pass 3 and the S parts are left out. With cohesion, h_o <= 0 carries the
bridge flag (-1 bridge, 0 none). Was 13 helpers per pair and 8 force groups. With rolling
or twisting resistance, openmm_rolling adds three helpers per pair (W, M, T: the rolling
displacement, the moment, the twist angle), a bond in the kinematics group, the force pass
reads and writes T, and two groups (carry, moment) run before the apply pass, which adds the
moments to the torques; a model without them builds the very System of before.

The step (one CustomIntegrator step; per-DOF variables role and axis only):

1. v += kc dt f5/m on every massive particle, f5 the apply force (evaluated here, once per
   step: the assignments of the last step moved the helpers); on a helper f5 = 0 (gated
   reads) and v stays 0. Leapfrog: kc = 1, one kick for the second half kick of a step and
   the first of the next; `push` applies the first half kick of its state in NumPy (with
   the state's force and torque, or none for a state with ``mid_step``) and sets kc = 0 for
   the first step; `pull` adds the last half kick with the apply force of the helpers;
2. l_a *= 1 + ė_a dt (ė_a: integrator globals ``ex, ey, ez`` set by `advance`);
3. drift: X += dt v / lam (helpers: v = 0, unchanged); Om position = dt v(Om) = ψ;
4. passes 1-4, each followed by x = f_g on the particles it writes (one per-DOF
   computation per pass).
That is 6 per-DOF computations per step with friction (5 without) and 5 force evaluations
(4): it was 8 computations with 5 per-DOF variables (fsave, umax, xb, role, axis).

Cost on OpenMM's CPU platform. Its bonded custom forces and CustomIntegrator are the
Reference kernels (one thread, double precision). Measured with bench/openmm_profile.py
and `perf` (CPU time of the process, least of repeats, Threads=1, shared 2-core machine at
load average 6-8; the dense 100 kPa states of data/):

* every per-DOF computation loops over every DOF of every massive particle and draws one
  uniform and one Gaussian random number per DOF whether the expression uses them or not
  (ReferenceCustomDynamics::computePerDof; computePerParticle, used for vector expressions,
  draws as many and is slower: 71 ns per DOF); measured floor 18 ns per DOF and computation
  (expression v+1, no per-DOF variable), + ~1.7 ns per per-DOF variable. In the profile of
  a step at N = 4000 the random numbers (Box-Muller with a log, SFMT) are 39 % of the time.
  Massless particles are skipped: ~1.5 ns per DOF.
* each bond costs ~21 ns per coordinate of its particles (the variables and the derivative
  expressions, even those that are 0) plus its non-zero outputs; each force evaluation
  ~2 ms of fixed work at 83,000 particles (forces cleared and copied, the CPU platform's
  float copy of the positions).
* N = 4000 (17,728 pairs, 82,912 particles, 248,736 DOF): 57-75 ms per step = 13-17 steps/s
  per core, CPU time growing with the machine's load (in four A/B runs the layout before
  took 72-82 ms, 1.2-1.4 times as long, in the same conditions). By
  difference (the same System with every mass 0: 33.5 ms; the same integrator with empty
  forces: 34.3 ms; both: 57.2 ms): per-DOF computations ~24 ms (6 x 248,736 DOF x ~16 ns),
  bond evaluations ~23 ms, fixed cost of the 5 evaluations ~10 ms. N = 500: 7.6-8.5 ms per
  step, 117-132 steps/s (before: 9.1-10.5 ms). Wall time on a loaded machine is this divided
  by the share of a core the process gets.
* memory (Context + System, CPU platform): 77 MB at N = 4000, 516 MB at N = 32000, ~3.6 kB
  per pair.
* a list rebuild makes a new Context (CPU time, load 7): N = 500 1.6 s, N = 4000 2.0 s,
  N = 32000 (141,824 pairs) 6.1 s, i.e. ~1.5 s of Lepton compile plus ~27 µs per pair (the
  bonds of the five passes are added from Python at ~3 µs each: 3.8 s of the 6.1 s at
  N = 32000).

Neighbour-list validity: the U helpers keep umax = running max over the steps of
|lam∘(X - X_build)| per component (u, the displacement relative to the affine flow, in real
units; X_build: per-bond parameters of the umax bonds, updated by `push`), written after
every drift, so max_i |U_i| >= max over the steps of max_i |u_i|; the cell
term is monotone in time within a chunk (constant ė), hence maximal at one of its ends. After
a chunk the bound 2 U + C (2 R_max + skin) < skin is checked. If violated, the state at the
start of the chunk (a Context checkpoint) is restored and a shorter chunk is run, its length
estimated by a linear extrapolation of the bound with a safety factor of 1/2; if it passes,
`advance` returns (k, True) (k steps done, rebuild now), otherwise the chunk start is
restored again and `advance` returns (0, True). No contact can be missed, at the cost of at
most two extra chunk runs around each rebuild.
"""

from __future__ import annotations

import dataclasses
import re
from typing import TYPE_CHECKING

import numpy as np
import openmm

from openmm_gran.contact.expr import translate
from openmm_gran.contact.law import PairConstants
from openmm_gran.engine.backends import openmm_rolling, openmm_walls
from openmm_gran.engine.backends.base import ROLLING_KEY, TWIST_KEY, Backend, Dynamics, Static

if TYPE_CHECKING:  # the annotations only
    from openmm_gran.contact.law import ContactLaw

#: lower bound under square roots whose argument cannot vanish for a physical state
_TINY = "1e-300"


def available_platforms() -> list[str]:
    return [
        openmm.Platform.getPlatform(k).getName() for k in range(openmm.Platform.getNumPlatforms())
    ]


# --------------------------------------------------------------------------- expressions
class _Defs:
    """Intermediate definitions of a Lepton expression, written in dependency order."""

    def __init__(self):
        self.items: list[tuple[str, str]] = []
        self.names: set[str] = set()

    def __call__(self, name: str, expr: str) -> str:
        if name in self.names:
            raise ValueError(f"definition {name!r} written twice in one expression")
        self.names.add(name)
        self.items.append((name, expr))
        return name

    def vec(self, name: str, exprs) -> tuple[str, str, str]:
        return tuple(self(f"{name}{c}", e) for c, e in zip("xyz", exprs))

    def expression(self, energy: str) -> str:
        """OpenMM's form: the energy first, then the definitions it uses (Lepton parses and
        expands every definition given, used or not), each one usable by those before it."""
        used, keep = set(re.findall(r"[A-Za-z_]\w*", energy)), []
        for n, e in reversed(self.items):
            if n in used:
                keep.append((n, e))
                used.update(re.findall(r"[A-Za-z_]\w*", e))
        return "; ".join([energy] + [f"{n}={e}" for n, e in keep])


def _cross(a, b):
    return (
        f"({a[1]}*{b[2]}-{a[2]}*{b[1]})",
        f"({a[2]}*{b[0]}-{a[0]}*{b[2]})",
        f"({a[0]}*{b[1]}-{a[1]}*{b[0]})",
    )


def _dot(a, b):
    return f"({a[0]}*{b[0]}+{a[1]}*{b[1]}+{a[2]}*{b[2]})"


def _pos(k):
    return (f"x{k}", f"y{k}", f"z{k}")


#: per-DOF code of the particles' roles (grains, rotation helpers, helpers of a pair)
ROLE = {
    "grain": 1,
    "om": 3,
    "U": 4,
    "F": 5,
    "R": 6,
    "N": 7,
    "Q": 8,
    # rolling/twisting helpers (only with rolling or twisting resistance; the wall
    # helpers of openmm_walls use 9-11)
    "W": 12,
    "M": 13,
    "T": 14,
}

#: exponent e of the gate scale 2^e, per precision of the force kernels (see `_gated`)
GATE_EXPONENT = {"double": 600, "mixed": 100, "single": 100}


def _gated(D: _Defs, k: int, exponent: int = 600) -> tuple[str, str, str]:
    """The coordinates of bond particle k through a *gate*: floor(x 2^e) 2^-e.

    Lepton differentiates floor() to 0, so the energy's derivative through a gated read is
    exactly 0 (Lepton drops it at compile time), while the value is x itself, bit for bit:
    x 2^e is exact (a power of two), and for |x| >= 2^(52-e) it is an integer-valued double,
    which floor() returns unchanged. Below 2^(52-e) (2^-548 in double) x is rounded down to
    a multiple of 2^-e, a change far below any physical value (in single precision, e = 100:
    below 2^-77). So a pass reads its inputs at no derivative cost, its force on every input
    is 0, and it may write its output into the particle it reads it from."""
    s, si = repr(2.0**exponent), repr(2.0**-exponent)
    return D.vec(f"g{k}", [f"floor({c}*{s})*{si}" for c in _pos(k)])


def _write(values_and_targets) -> str:
    """Energy -sum value·T: its force on each target particle T is exactly the value."""
    terms = []
    for vals, k in values_and_targets:
        terms += [f"({v})*{t}" for v, t in zip(vals, _pos(k)) if v is not None]
    return "-(" + "+".join(terms) + ")"


def _lep(expr: str, **rename) -> str:
    """A sub-model formula in Lepton syntax, its names bound to this backend's variables."""
    return translate(expr, "lepton", rename)


def _geometry(D: _Defs, xi, xj):
    """Branch vector r = lam∘(X_j - X_i + img∘L0), |r|, overlap h, normal n."""
    r = D.vec(
        "r", [f"{lam}*({b}-{a}+o{c})" for lam, a, b, c in zip(("lx", "ly", "lz"), xi, xj, "xyz")]
    )
    return _branch(D, r)


def _branch(D: _Defs, r):
    """|r|, overlap h and normal n of the branch vector r (definitions rx, ry, rz)."""
    D("d2", _dot(r, r))
    D("d", f"sqrt(max(d2,{_TINY}))")
    D("ss", "ri+rj")
    h = D("h", "(ss*ss-d2)/(ss+d)")
    n = D.vec("n", [f"{c}/d" for c in r])
    return r, h, n


def _lever(D: _Defs, h: str):
    """Lever arms l = R - h/2 (zero when h <= 0)."""
    D("touch", f"select(step(-{h}),0,1)")
    return D("li", f"select(touch,ri-0.5*{h},0)"), D("lj", f"select(touch,rj-0.5*{h},0)")


def _law(law):
    if law is None:
        from openmm_gran.state.state import ContactModel

        law = ContactModel().law()
    return law


def _old_normal(D: _Defs, rb):
    """n_o = Rb/|Rb| (0 where Rb = 0) and |Rb| (a guard value where Rb = 0)."""
    D("rb2", _dot(rb, rb))
    D("rbn", f"sqrt(max(rb2,{_TINY}))")
    return D.vec("no", [f"{c}/rbn" for c in rb])


def geometry_expression(law: ContactLaw | None = None, gate: int = 600) -> str:
    """Pass 1, geometry and old tangential force. Bond (1 i, 2 j, 3 R, 4 F, 5 N, 6 Q):
    N = n, Q = (h, h_o, 0) with h_o = R_i + R_j - |Rb| (R_i + R_j where Rb = 0); with
    friction F = S = Fc - (Fc·n_o) n_o. With cohesion, h_o <= 0 is replaced by -1 where a
    bridge joins the distant pair (non-zero Fc) and by 0 where none does: "bridge at the
    last step" is then h_o != 0, and h_o > 0 (where the rescale applies) is unchanged."""
    law = _law(law)
    D = _Defs()
    xi, xj, rb, fo = (_gated(D, k, gate) for k in range(1, 5))
    r, h, n = _geometry(D, xi, xj)
    no = _old_normal(D, rb)
    ho = D("ho", "ss-select(rb2,rbn,0)")
    if law.cohesive:
        ho = D("hob", f"select(step(-ho),select({_dot(fo, fo)},-1,0),ho)")
    out = [(n, 5), ((h, ho, None), 6)]
    if not law.frictionless:
        D("fon", _dot(fo, no))
        out.append(([f"({f}-fon*{c})" for f, c in zip(fo, no)], 4))
    return D.expression(_write(out))


def kinematics_expression(law: ContactLaw | None = None, gate: int = 600) -> str:
    """Pass 2, relative displacement and rotation of the old tangential force. Bond (1 i,
    2 j, 3 Om_i, 4 Om_j, 5 F, 6 R, 7 N, 8 Q), F = S: R = Δ = (r - Rb) - (l_i ψ_i + l_j ψ_j)
    × (n + n_o)/2 with lever arms l = R - h/2; with friction also F = S + φ×S, with
    φ = n_o × n + (½(ψ_i + ψ_j)·n) n the rotation of the pair, and Q = (h, h_o, |S|)."""
    law = _law(law)
    D = _Defs()
    xi, xj, psi_i, psi_j, s, rb, n, q = (_gated(D, k, gate) for k in range(1, 9))
    r = D.vec(
        "r", [f"{lam}*({b}-{a}+o{c})" for lam, a, b, c in zip(("lx", "ly", "lz"), xi, xj, "xyz")]
    )
    no = _old_normal(D, rb)
    li, lj = _lever(D, q[0])
    a = [f"({li}*{p}+{lj}*{w})" for p, w in zip(psi_i, psi_j)]
    nm = [f"(0.5*({c}+{o}))" for c, o in zip(n, no)]
    dl = D.vec("dl", [f"(({c}-{b})-{x})" for c, b, x in zip(r, rb, _cross(a, nm))])
    if law.frictionless:
        return D.expression(_write([(dl, 6)]))
    hpsi = D("hpsi", f"0.5*{_dot([f'({p}+{w})' for p, w in zip(psi_i, psi_j)], n)}")
    phi = D.vec("phi", [f"({x}+{hpsi}*{c})" for x, c in zip(_cross(no, n), n)])
    sa = [f"({x}+{y})" for x, y in zip(s, _cross(phi, s))]
    sm = f"sqrt({_dot(s, s)})"
    return D.expression(_write([(dl, 6), (sa, 5), ((q[0], q[1], sm), 8)]))


def rotation_expression(law: ContactLaw | None = None, gate: int = 600) -> str:
    """Pass 3 (friction only), objectivity and unloading. Bond (1 F, 2 N, 3 Q), F = S + φ×S:
    F = S' = P_n(S + φ×S) |S|/|P_n(S + φ×S)| times the tangential sub-model's rescale
    where 0 < h and 0 < h_o."""
    law = _law(law)
    D = _Defs()
    sa, n, q = (_gated(D, k, gate) for k in range(1, 4))
    h, ho, sm = q
    D("san", _dot(sa, n))
    s1 = D.vec("sb", [f"({x}-san*{c})" for x, c in zip(sa, n)])
    return D.expression(_write([(_rescaled(D, law, s1, h, ho, sm, "ri+rj"), 1)]))


def _rescaled(D, law, s1, h, ho, sm, h_apart: str):
    """S' of the rotation passes (pairs and walls): the projected ``s1`` with its magnitude
    restored to |S| = ``sm``, times the tangential sub-model's rescale where 0 < h and
    0 < h_o (``h_apart``: the h the rescale is evaluated at where apart, never used)."""
    D("touch", f"select(step(-{h}),0,1)")
    D("hm", f"select(touch,{h},{h_apart})")
    D("s12", _dot(s1, s1))
    D("ratio", f"select(s12,{sm}/sqrt(s12),0)")
    D("pos", f"select(step(-{ho}),0,1)*touch")
    D("hog", f"select(pos,{ho},1)")
    D("scale", f"select(pos,{_lep(law.tangential.formula('rescale'), h='hm', ho='hog')},1)")
    return [f"(({x}*ratio)*scale)" for x in s1]


def force_expression(law: ContactLaw | None = None, gate: int = 600) -> str:
    """Pass 4, the new contact force. Bond (1 i, 2 j, 3 F, 4 R, 5 N, 6 Q), F = S', R = Δ:
    normal force from the normal and damping sub-models, trial tangential force
    S' - K_T Δ_t, Coulomb cap, cohesion; writes F = Fc_new and R = r."""
    law = _law(law)
    tangential = not law.frictionless
    D = _Defs()
    xi, xj, sp, dl, n, q = (_gated(D, k, gate) for k in range(1, 7))
    r = D.vec(
        "r", [f"{lam}*({b}-{a}+o{c})" for lam, a, b, c in zip(("lx", "ly", "lz"), xi, xj, "xyz")]
    )
    h = q[0]
    dn = D("dn", _dot(dl, n))
    fn = _normal_force(D, law, h, dn)
    tang = ["", "", ""]
    if tangential:
        kt = D("kt", _lep(law.tangential.formula("stiffness")))
        dtv = [f"({x}-dn*{c})" for x, c in zip(dl, n)]
        tr = D.vec("tr", [f"({x}-{kt}*{y})" for x, y in zip(sp, dtv)])
        # Coulomb: |S_tr| > mu F_N -> S_tr mu F_N/|S_tr| (tr2 = 0: S_tr = 0, fac unused)
        D("tr2", _dot(tr, tr))
        D("trm", f"sqrt(max(tr2,{_TINY}))")
        D("cap", f"mu*{fn}")
        # min(1, cap/trm): the value of select(step(cap-trm), 1, cap/trm), with one copy of
        # cap and trm in the expanded tree instead of two (Lepton compile time)
        D("fac", "min(1,cap/trm)")
        tang = [f"+{t}*fac" for t in tr]
    fc = _contact_force(D, law, h, q[1], fn, n, tang)
    out = [(fc, 3), (r, 4)]
    if law.rolls:
        # 7th particle T: (theta, -, -) -> (theta, F_crit, 0), F_crit = LAMMPS' Fncrit
        # (repulsive F_N, plus F0 in contact with capillary cohesion: F_N - F_c)
        t = _gated(D, 7, gate)
        fcoh = "-fcin" if law.cohesive else ""
        out.append(((t[0], D("fcrit", f"select(touch,{fn}{fcoh},0)"), "0"), 7))
    return D.expression(_write(out))


def _normal_force(D, law, h, dn) -> str:
    """The normal force of the force passes (pairs and walls), ENGINE.md step 4: F_el and
    K_N of the normal sub-model at h (1 where apart: finite, unused), the damping F_d of
    the normal step ``dn``, F_N = max(F_el + F_d, 0). Defines touch, hs, fel, kn, fd, fn."""
    D("touch", f"select(step(-{h}),0,1)")
    D("hs", f"select(touch,{h},1)")
    D("fel", _lep(law.normal.formula("force"), h="hs"))
    D("kn", _lep(law.normal.formula("stiffness"), h="hs"))
    D("fd", _lep(law.damping.formula("force"), dn=dn))
    return D("fn", "max(fel+fd,0)")


def _contact_force(D, law, h, bridged, fn, n, tang) -> list:
    """Fc_new of the force passes: (F_N + cohesion) n + the capped tangential force
    ``tang`` in contact; the capillary force of a live bridge at a gap (``bridged``: the
    last step's h_o != 0, geometry_expression), else 0."""
    if not law.cohesive:
        return [f"select(touch,{fn}*{c}{t},0)" for c, t in zip(n, tang)]
    cohesion = law.cohesion
    g = D("gs", f"select(touch,cd,-{h})")
    live = f"select({bridged},1,0)*select(step({g}-cd),0,1)*select(step(-{g}),0,1)"
    D("fcin", _lep(cohesion.formula("contact_force")))
    D("fcout", f"select({live},{_lep(cohesion.formula('distant_force'), g='gs')},0)")
    return [f"select(touch,({fn}+fcin)*{c}{t},fcout*{c})" for c, t in zip(n, tang)]


def apply_expression(gate: int = 600, moment: bool = False) -> str:
    """Forces and torques. Bond (1 i, 2 j, 3 Om_i, 4 Om_j, 5 F, 6 R), F = Fc, R = r (pass 4
    wrote them; after a push, the state's Fc and Rb) read through the gate, n and h computed
    from R by the geometry's formulas (bit for bit those of the passes, r being the same
    number): E = -Fc·(X_j - X_i + img∘L0) + (l_i ψ_i + l_j ψ_j)·(n×Fc) is linear in the raw X
    and ψ, so its force on j is exactly +Fc, on i -Fc, on Om_i the torque -l_i n×Fc, whatever
    the value of ψ. With ``moment`` (rolling/twisting variants) a 7th particle M holds the
    rolling and twisting moment on i (pass `moment_expression`): E += -ψ_i·M + ψ_j·M, the
    torque +M on Om_i and -M on Om_j."""
    D = _Defs()
    fc, rr = _gated(D, 5, gate), _gated(D, 6, gate)
    r = D.vec("r", rr)
    _, h, n = _branch(D, r)
    li, lj = _lever(D, h)
    dx = [f"({c}2-{c}1+o{c})" for c in "xyz"]
    t = D.vec("t", _cross(n, fc))
    energy = f"-{_dot(fc, dx)}+{li}*{_dot(_pos(3), t)}+{lj}*{_dot(_pos(4), t)}"
    if moment:
        m = _gated(D, 7, gate)
        energy += f"-{_dot(_pos(3), m)}+{_dot(_pos(4), m)}"
    return D.expression(energy)


def umax_expression(gate: int = 600) -> str:
    """Neighbour-list bookkeeping, one bond per grain (1 grain, 2 its U helper), in the
    group of pass 1 (after the drift): U = max(U, |lam∘(X - X_build)|) per component, X_build
    the per-bond parameters (bx, by, bz). Both read through the gate: no force on the grain."""
    D = _Defs()
    x, u = _gated(D, 1, gate), _gated(D, 2, gate)
    vals = [
        f"max({uc},abs({lam}*({xc}-b{c})))"
        for uc, lam, xc, c in zip(u, ("lx", "ly", "lz"), x, "xyz")
    ]
    return D.expression(_write([(vals, 2)]))


def geo_params() -> tuple[str, ...]:
    return ("ri", "rj", "ox", "oy", "oz")


class OpenMMBackend(Backend):
    """ENGINE.md time step on an OpenMM platform (CUDA, OpenCL, CPU, Reference)."""

    name = "openmm"
    tracks_energy = False

    def __init__(self, static: Static, platform: str = "Reference", properties: dict | None = None):
        super().__init__(static)
        names = available_platforms()
        if platform not in names:
            raise ValueError(
                f"unknown OpenMM platform {platform!r}; available platforms: {', '.join(names)}"
            )
        self.platform_name = platform
        self.name = f"OpenMM-{platform}"
        self.platform = openmm.Platform.getPlatformByName(platform)
        self.properties = dict(properties or {})
        if platform in ("CUDA", "OpenCL", "HIP"):
            self.properties.setdefault("Precision", "double")
            self.precision = self.properties["Precision"]
        else:
            self.precision = "double"
        self._precision_checked = platform not in ("OpenCL",)
        self.law = static.law()
        self.tangential = not self.law.frictionless
        self.context = None
        self.contexts_created = 0  # new Contexts are made only when the pair list changes
        self._built_for = None
        self.integrator = None
        self._dyn = None

    # ------------------------------------------------------------------ system
    #: helper particles of a pair, in this order (per pair, after the 2N grains and Om's);
    #: with rolling or twisting resistance followed by openmm_rolling.ROLES (`_roles`)
    ROLES = ("F", "R", "N", "Q")

    def _roles(self) -> tuple:
        return self.ROLES + (openmm_rolling.ROLES if self.law.rolls else ())

    def _passes(self, gate: int):
        """The force groups in evaluation order, each a list of bonds (expression, bond
        roles, roles written, per-bond parameters); the apply group comes last. With rolling
        or twisting, openmm_rolling adds its bonds (and two groups before the apply)."""
        law = self.law
        geo = geo_params()
        coh = ("cf", "ca", "cd") if law.cohesive else ()
        rt = openmm_rolling.bonds(law, gate) if law.rolls else None
        tr = ("T",) if law.rolls else ()
        passes = [
            [
                (
                    geometry_expression(law, gate),
                    ("i", "j", "R", "F", "N", "Q"),
                    ("N", "Q") if law.frictionless else ("N", "Q", "F"),
                    geo,
                )
            ],
            [
                (
                    kinematics_expression(law, gate),
                    ("i", "j", "Omi", "Omj", "F", "R", "N", "Q"),
                    ("R",) if law.frictionless else ("R", "F", "Q"),
                    geo,
                )
            ]
            + (rt["kinematics"] if rt else []),
        ]
        if not law.frictionless:
            passes.append([(rotation_expression(law, gate), ("F", "N", "Q"), ("F",), ("ri", "rj"))])
        passes.append(
            [
                (
                    force_expression(law, gate),
                    ("i", "j", "F", "R", "N", "Q") + tr,
                    ("F", "R") + tr,
                    ("ox", "oy", "oz", "kh", "at", "ms") + coh,
                )
            ]
        )
        if rt:
            passes += [rt["carry"], rt["moment"]]
        passes.append(
            [
                (
                    apply_expression(gate, moment=law.rolls),
                    ("i", "j", "Omi", "Omj", "F", "R") + (("M",) if law.rolls else ()),
                    (),
                    ("ri", "rj", "ox", "oy", "oz"),
                )
            ]
        )
        return passes

    def _system(self, dyn: Dynamics, gate: int):
        """The System (grains, Om's, helpers; the two force groups) and its integrator."""
        system = self._particles()
        passes = self._passes(gate)
        self._add_pair_forces(system, dyn, gate, passes)
        it = self._integrator(passes)
        self._apply_group = len(passes)
        return system, it

    def _particles(self):
        """A System with the grains, their Om's and the helper particles."""
        st = self.static
        n, npair = self.n, self.npair
        system = openmm.System()
        # fixed grains and their Om have mass 0: the integrator leaves them alone (OpenMM
        # skips massless particles in every per-DOF computation); forces on them are computed
        free = ~np.asarray(st.fixed, bool)
        for k in range(n):
            system.addParticle(float(st.mass[k]) if free[k] else 0.0)
        for k in range(n):
            system.addParticle(float(st.inertia[k]) if free[k] else 0.0)
        for _ in range(n + len(self._roles()) * npair + self._n_wall_helpers):
            system.addParticle(1.0)

        return system

    def _add_pair_forces(self, system, dyn: Dynamics, gate: int, passes) -> None:
        """The umax bonds, the value passes (one force group each) and the walls' forces."""
        st = self.static
        npair, index = self.npair, self._index
        c = dyn.consts
        off = np.asarray(dyn.img, float).reshape(-1, 3) * self.L0
        bond_values = {
            "kh": c.hertz,
            "at": c.alpha_t,
            "ms": c.mstar,
            "ri": c.ri,
            "rj": c.rj,
            "ox": off[:, 0],
            "oy": off[:, 1],
            "oz": off[:, 2],
            "cf": c.cap_force,
            "ca": c.cap_a,
            "cd": c.cap_rupture,
        }
        globals_ = {
            "lx": 1.0,
            "ly": 1.0,
            "lz": 1.0,
            "mu": float(st.friction),
            "zeta": float(st.damping_ratio),
            "gdt": float(st.dt),
            **openmm_rolling.global_values(st.contact_model()),
        }
        fu = openmm.CustomCompoundBondForce(2, umax_expression(gate))
        for name in ("lx", "ly", "lz"):
            fu.addGlobalParameter(name, 1.0)
        for name in ("bx", "by", "bz"):
            fu.addPerBondParameter(name)
        for k, b in enumerate(self._xb_of(dyn).tolist()):
            fu.addBond([k, index["U"][k]], b)
        fu.setForceGroup(1)
        system.addForce(fu)
        self._umax_force = fu
        bonds = [(g, b) for g, group in enumerate(passes, start=1) for b in group]
        for group, (expr, broles, _written, params) in bonds:
            f = openmm.CustomCompoundBondForce(len(broles), expr)
            for name, value in globals_.items():
                if re.search(rf"\b{name}\b", expr):
                    f.addGlobalParameter(name, value)
            for name in params:
                f.addPerBondParameter(name)
            if npair:
                parts = np.stack([index[r] for r in broles], axis=1).tolist()
                vals = (
                    np.stack([np.asarray(bond_values[q], float) for q in params], axis=1).tolist()
                    if params
                    else [[]] * npair
                )
                for p, v in zip(parts, vals):
                    f.addBond(p, v)
            f.setForceGroup(group)
            system.addForce(f)
        openmm_walls.add_forces(self, system, gate, apply_group=len(passes))

    def _integrator(self, passes):
        """The leapfrog CustomIntegrator: kick, cell, walls, drift, the passes' assignments."""
        st = self.static
        it = openmm.CustomIntegrator(float(st.dt))
        for name in ("ex", "ey", "ez", "kc"):
            it.addGlobalVariable(name, 0.0)
        # per-DOF variables, few (the Reference kernels copy every one for every DOF and
        # computation): the role of the particle (ROLE codes) and the axis of the DOF
        for name in ("role", "axis"):
            it.addPerDofVariable(name, 0.0)
        lam = "select(axis,select(axis-1,lz,ly),lx)"
        om = f"delta(role-{ROLE['om']})"
        # leapfrog: the second half kick of a step and the first of the next are one kick
        # (kc = 1); `push` applies the first half kick of its state (kc = 0 for the first
        # step), `pull` adds the last half kick. The kick reads the apply force directly
        # (evaluated once per step, at its start: the assignments of the last step moved
        # the helpers); it runs on every massive particle: the apply force on a helper is 0
        # (gated reads) and so is its velocity, fixed grains are massless
        fa = f"f{len(passes)}"
        it.addComputePerDof("v", f"v + kc*dt*{fa}/m")
        it.addComputeGlobal("kc", "1")
        for lname, ename in (("lx", "ex"), ("ly", "ey"), ("lz", "ez")):
            it.addComputeGlobal(lname, f"{lname}*(1+{ename}*dt)")
        openmm_walls.add_motion(self, it)
        # drift (helpers: v = 0, x unchanged); Om position = rotation increment ψ = dt ω
        it.addComputePerDof("x", f"select({om}, dt*v, x + dt*v/{lam})")
        # value passes, each followed by the assignment of the helpers it writes; the U
        # helpers (umax bonds) are written with pass 1. The Om positions keep ψ until the
        # next drift: pass 2 reads them, the apply energy is linear in them (its torque
        # does not depend on their value)
        for g, group in enumerate(passes[:-1], start=1):
            written = tuple(r for b in group for r in b[2])
            roles = written + (("U",) if g == 1 else ())
            w = "+".join(f"delta(role-{ROLE[r]})" for r in roles)
            it.addComputePerDof("x", f"select({w}, f{g}, x)")
        openmm_walls.add_assignment(self, it)
        return it

    def _build(self, dyn: Dynamics) -> None:
        st = self.static
        n = len(st.radius)
        pi = np.asarray(dyn.pi, np.int64)
        pj = np.asarray(dyn.pj, np.int64)
        npair = len(pi)
        nh = len(self._roles())
        self.n, self.npair = n, npair
        self.npart = 3 * n + nh * npair
        self.L0 = np.asarray(dyn.lengths, float).copy()
        base = 3 * n + nh * np.arange(npair)
        index = {"i": pi, "j": pj, "Omi": n + pi, "Omj": n + pj, "U": 2 * n + np.arange(n)}
        index.update({name: base + k for k, name in enumerate(self._roles())})
        self._index = index
        self._n_wall_helpers = openmm_walls.layout(self, n, self.npart)
        self.npart += self._n_wall_helpers
        self.context, it = self._make_context(dyn)
        self._xb = self._xb_of(dyn)
        self.integrator = it
        self.contexts_created += 1

        free = ~np.asarray(st.fixed, bool)
        role = np.empty(self.npart)
        role[:n] = ROLE["grain"]
        role[n : 2 * n] = ROLE["om"]
        for name in self._roles() + ("U",):
            role[index[name]] = ROLE[name]
        openmm_walls.roles(self, role)
        it.setPerDofVariableByName("role", np.repeat(role[:, None], 3, axis=1))
        it.setPerDofVariableByName("axis", np.tile([0.0, 1.0, 2.0], (self.npart, 1)))
        self._free = free

    def _make_context(self, dyn: Dynamics):
        """(Context, integrator, mask of the written helpers); the gate of the passes
        follows the precision (OpenCL falls back from double where the device refuses it)."""
        if self._precision_checked:
            system, it = self._system(dyn, GATE_EXPONENT.get(self.precision, 100))
            return openmm.Context(system, it, self.platform, self.properties), it
        requested = self.properties.get("Precision", "double")
        order = ["double", "mixed", "single"] if requested == "double" else [requested]
        err = None
        for prec in order:
            props = dict(self.properties, Precision=prec)
            system, it = self._system(dyn, GATE_EXPONENT[prec])
            try:
                ctx = openmm.Context(system, it, self.platform, props)
            except Exception as exc:  # openmm.OpenMMException
                err = exc
                continue
            self.properties = props
            self.precision = prec
            self._precision_checked = True
            return ctx, it
        raise err

    # --------------------------------------------------------------- interface
    def _layout_key(self, dyn: Dynamics):
        """What the System depends on: the pair list, its constants, the kernel variant."""
        c = dyn.consts
        arrays = (dyn.pi, dyn.pj, dyn.img) + tuple(
            getattr(c, f.name) for f in dataclasses.fields(c)
        )
        return (
            self.law.kernel_key,
            self.tangential,
            float(self.static.dt),
            tuple(np.asarray(a).tobytes() for a in arrays),
        )

    def push(self, dyn: Dynamics) -> None:
        st = self.static
        # the contact model may have changed since the last push (Simulation.set_friction,
        # set_cohesion): parameter values are changed in place, the System is rebuilt only
        # when the pair list or the variant of the passes changes
        self.law = st.law()
        self.tangential = not self.law.frictionless
        key = self._layout_key(dyn)
        if self.context is None or key != self._built_for:
            self._build(dyn)
            self._built_for = key
        else:
            params = {
                "mu": st.friction,
                "zeta": st.damping_ratio,
                **openmm_rolling.global_values(st.contact_model()),
            }
            for name, val in params.items():
                try:
                    self.context.setParameter(name, float(val))
                except Exception:  # noqa: BLE001 - a parameter no pass of this variant uses
                    pass
        n = self.n
        fixed = ~self._free
        x = np.asarray(dyn.x, float)
        v = np.array(dyn.v, float)
        v[fixed] = 0.0
        w = np.array(dyn.w, float)
        w[fixed] = 0.0
        # reference-frame positions X = x/lam with lam = L/L0 (L0: lengths at the build;
        # lam = 1 right after a build, and the System's per-bond offsets img∘L0 stay valid)
        lam = np.asarray(dyn.lengths, float) / self.L0
        pos = np.zeros((self.npart, 3))
        vel = np.zeros((self.npart, 3))
        pos[:n] = x / lam
        # the first half kick of the next step with the state's force and torque (none if the
        # state has it already, Dynamics.mid_step), done here: the integrator's kick reads the
        # apply force of the helpers, and its first step after a push kicks by 0 (kc = 0)
        half = 0.0 if getattr(dyn, "mid_step", False) else 0.5 * float(st.dt)
        free = self._free[:, None]
        vel[:n] = np.where(
            free, v + half * np.asarray(dyn.force, float) / np.asarray(st.mass, float)[:, None], v
        )
        vel[n : 2 * n] = np.where(
            free,
            w + half * np.asarray(dyn.torque, float) / np.asarray(st.inertia, float)[:, None],
            w,
        )
        pos[self._index["F"]] = np.asarray(dyn.fc, float).reshape(-1, 3)
        pos[self._index["R"]] = np.asarray(dyn.rb, float).reshape(-1, 3)
        if self.law.rolls:
            self._push_rolling(dyn, pos)
        openmm_walls.push(self, dyn, pos)
        build_lengths = np.asarray(dyn.build_lengths, float)
        xb = self._xb_of(dyn)
        ctx, it = self.context, self.integrator
        if not np.array_equal(xb, self._xb):
            # the list was rebuilt into the same pairs (same System): new build positions
            for k, b in enumerate(xb.tolist()):
                self._umax_force.setBondParameters(k, [k, int(self._index["U"][k])], b)
            self._umax_force.updateParametersInContext(ctx)
            self._xb = xb
        umax = np.abs(lam * (pos[:n] - xb))
        pos[self._index["U"]] = umax
        ctx.setPositions(pos)
        ctx.setVelocities(vel)
        for name, val in zip(("lx", "ly", "lz"), lam):
            ctx.setParameter(name, float(val))
        self._umax = umax
        it.setGlobalVariableByName("kc", 0.0)
        openmm_walls.push_parameters(self, dyn)
        self._build_lengths = build_lengths
        self._rmax = float(np.max(st.radius)) if len(st.radius) else 0.0
        self._time = float(dyn.time)
        self._step = int(dyn.step)
        self._dyn = dyn

    def _push_rolling(self, dyn: Dynamics, pos) -> None:
        """The rolling displacement (W helpers) and twist angle (T, first coordinate) of
        the pairs from ``dyn.extras`` (zero where absent); M and the rest of T are scratch."""
        P = self.npair
        ur = dyn.extras.get(ROLLING_KEY)
        tw = dyn.extras.get(TWIST_KEY)
        pos[self._index["W"]] = 0.0 if ur is None else np.asarray(ur, float).reshape(P, 3)
        pos[self._index["T"]] = 0.0
        if tw is not None:
            pos[self._index["T"], 0] = np.asarray(tw, float).reshape(P)

    def _pull_rolling(self, pos) -> dict:
        """The extras of a pulled state: the history of the W and T helpers."""
        if not self.law.rolls:
            return {}
        return {
            ROLLING_KEY: np.array(pos[self._index["W"]]).reshape(-1, 3),
            TWIST_KEY: np.array(pos[self._index["T"], 0]).reshape(-1),
        }

    def set_wall_velocities(self, velocity: np.ndarray) -> None:
        """The walls' velocities (W,) (m/s, along their axes) for the next chunks:
        integrator globals, no new push."""
        self._dyn.wall_velocity = np.array(velocity, float)
        for k, v in enumerate(self._dyn.wall_velocity):
            self.integrator.setGlobalVariableByName(f"wv{k}", float(v))

    def _xb_of(self, dyn: Dynamics) -> np.ndarray:
        """Build positions of the list in the reference frame of the System (n, 3)."""
        return np.asarray(dyn.build_x, float) * (self.L0 / np.asarray(dyn.build_lengths, float))

    def _lam(self) -> np.ndarray:
        return np.array([self.context.getParameter(k) for k in ("lx", "ly", "lz")])

    def _snapshot(self):
        # a Context checkpoint holds positions (the U helpers: umax), velocities, context
        # parameters and the integrator's global and per-DOF variables: fast, in C++
        return self.context.createCheckpoint(), self._time, self._step, self._umax

    def _restore(self, snap) -> None:
        ck, self._time, self._step, self._umax = snap
        self.context.loadCheckpoint(ck)

    def _read_umax(self) -> np.ndarray:
        pos = self.context.getState(getPositions=True).getPositions(asNumpy=True)._value
        self._umax = np.array(pos[self._index["U"]])
        return self._umax

    def _bound(self, lam_a: np.ndarray, lam_b: np.ndarray, umax: np.ndarray) -> float:
        """Left side of the validity criterion over a chunk with cell factors lam_a -> lam_b."""
        u = float(np.sqrt(np.max(np.einsum("ij,ij->i", umax, umax)))) if len(umax) else 0.0
        cell = max(
            np.max(np.abs(lam * self.L0 / self._build_lengths - 1.0)) for lam in (lam_a, lam_b)
        )
        return 2.0 * u + cell * (2.0 * self._rmax + self.static.skin)

    def _run(self, k: int):
        self.integrator.step(int(k))
        self._time += k * self.static.dt
        self._step += int(k)

    def advance(self, nsteps: int, strain_rate: np.ndarray) -> tuple[int, bool]:
        """Up to ``nsteps`` integrator steps at the constant strain rates (1/s, per axis,
        rates of L/L, extension positive); (steps done, needs rebuild) as
        :meth:`Backend.advance`."""
        if self.context is None:
            raise RuntimeError("push a state before advance")
        nsteps = int(nsteps)
        e = np.asarray(strain_rate, float).reshape(3)
        for name, val in zip(("ex", "ey", "ez"), e):
            self.integrator.setGlobalVariableByName(name, float(val))
        skin = self.static.skin
        lam0 = self._lam()
        snap = self._snapshot()
        b0 = self._bound(lam0, lam0, self._umax)
        if b0 >= skin:
            return 0, True
        if nsteps <= 0:
            return 0, False
        self._run(nsteps)
        b1 = self._bound(lam0, self._lam(), self._read_umax())
        if b1 < skin:
            return nsteps, False
        # violated somewhere in the chunk: restore, try a shorter chunk, then ask to rebuild
        self._restore(snap)
        k = int(0.5 * nsteps * (skin - b0) / max(b1 - b0, 1e-300))
        if k >= 1:
            self._run(k)
            if self._bound(lam0, self._lam(), self._read_umax()) < skin:
                return k, True
            self._restore(snap)
        return 0, True

    def _pulled_as_pushed(self, d: Dynamics) -> Dynamics:
        """No step since the push (or restored to it): the pushed state, whose first half
        kick the Context's velocities hold (fixed grains at rest, as `push` set them)."""
        v, w = np.array(d.v, float), np.array(d.w, float)
        v[~self._free] = 0.0
        w[~self._free] = 0.0
        return dataclasses.replace(
            d,
            x=np.array(d.x),
            v=v,
            w=w,
            force=np.array(d.force),
            torque=np.array(d.torque),
            lengths=np.array(d.lengths),
            pi=np.array(d.pi),
            pj=np.array(d.pj),
            img=np.array(d.img),
            fc=np.array(d.fc),
            rb=np.array(d.rb),
            consts=PairConstants(
                *[np.array(getattr(d.consts, f.name)) for f in dataclasses.fields(d.consts)]
            ),
            build_x=np.array(d.build_x),
            build_lengths=np.array(d.build_lengths),
            time=self._time,
            step=self._step,
            extras=dict(d.extras),
            wall_position=np.array(d.wall_position),
            wall_fc=np.array(d.wall_fc),
            wall_rb=np.array(d.wall_rb),
            wall_velocity=np.array(d.wall_velocity),
        )

    def step_count(self) -> int:
        """`Backend.step_count` without a download from the Context (`pull` reports it)."""
        if self.context is None:
            raise RuntimeError("push a state before pull")
        return int(self._step)

    def mid_step(self) -> bool:
        """`Backend.mid_step` without a download from the Context: the integrator always
        completes its steps, so only a state pushed mid-step and not yet stepped is."""
        if self.context is None:
            raise RuntimeError("push a state before pull")
        if self.integrator.getGlobalVariableByName("kc") == 0.0:
            return bool(getattr(self._dyn, "mid_step", False))
        return False

    def pull(self) -> Dynamics:
        if self.context is None:
            raise RuntimeError("push a state before pull")
        n = self.n
        d = self._dyn
        if self.integrator.getGlobalVariableByName("kc") == 0.0:
            return self._pulled_as_pushed(d)
        s = self.context.getState(getPositions=True, getVelocities=True)
        pos = s.getPositions(asNumpy=True)._value
        vel = s.getVelocities(asNumpy=True)._value
        # force and torque of the last step: the apply pass at the present helpers
        fsave = (
            self.context.getState(getForces=True, groups={self._apply_group})
            .getForces(asNumpy=True)
            ._value
        )
        lam = self._lam()
        sf, sr = self._index["F"], self._index["R"]
        v, w = np.array(vel[:n]), np.array(vel[n : 2 * n])
        # leapfrog: the Context holds the velocities of mid-step (t - dt/2); add the second
        # half kick of the last step with its force (free grains)
        half = 0.5 * float(self.static.dt)
        free = self._free[:, None]
        v = np.where(free, v + half * fsave[:n] / np.asarray(self.static.mass)[:, None], v)
        w = np.where(
            free, w + half * fsave[n : 2 * n] / np.asarray(self.static.inertia)[:, None], w
        )
        return dataclasses.replace(
            d,
            x=np.array(pos[:n]) * lam,
            v=v,
            w=w,
            force=fsave[:n].copy(),
            torque=fsave[n : 2 * n].copy(),
            lengths=lam * self.L0,
            pi=np.array(d.pi),
            pj=np.array(d.pj),
            img=np.array(d.img),
            fc=np.array(pos[sf]).reshape(-1, 3),
            rb=np.array(pos[sr]).reshape(-1, 3),
            consts=PairConstants(
                *[np.array(getattr(d.consts, f.name)) for f in dataclasses.fields(d.consts)]
            ),
            build_x=np.array(d.build_x),
            build_lengths=np.array(d.build_lengths),
            time=self._time,
            step=self._step,
            mid_step=False,
            extras={**d.extras, **self._pull_rolling(pos)},
            **openmm_walls.pull(self, pos),
        )
