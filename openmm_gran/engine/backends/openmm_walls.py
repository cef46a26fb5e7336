"""Gravity and the grain-wall contacts of the OpenMM backend (docs/ENGINE.md "Walls").

Layout, after the particles of `openmm_backend` (grains, Om's, U's, the helpers of the
pairs): three helper particles per (grain, wall), WF (the force by the wall on the grain
at the last step) and WR (the branch vector r = x - position e_axis then), which carry
the history, and WQ (scratch), in the order g * W + w. Every (grain, wall) has them: no
list, no validity criterion (W is a handful).

Per wall k (axis a and side s are literals of its expressions):

* context parameter ``wp<k>``: the position of its plane (m); integrator global ``wv<k>``:
  its velocity (m/s), set between chunks (`set_wall_velocities`); the integrator moves
  it, wp += wv dt, once per step before the drift (the Numba kernel's arithmetic);
* three wall passes (force groups `GROUPS`, after the pair passes, each followed by the
  assignment of the helpers it writes), cut as the pair passes are so that Lepton's
  expanded trees stay small (one pass with the whole update took 124 s to compile on the
  loaded development machine, the three 0.2, 0.2 and 3.4 s): kinematics (grain X, Om,
  WF, WR, WQ) -> WR = Δ, WQ = (h, h_o, |S|), WF = S + φ×S; rotation (WF, WQ) -> WF = S';
  force (X, WF, WR, WQ) -> WF = Fc_new, WR = r. It is the grain-grain update of the pair
  passes with R* = R, m* = m, a constant normal n = s e_a and no rotation of the wall;
* the wall apply bonds (grain, Om, WF, WR) in the apply group: E = -Fc·X + l ψ·(n×Fc),
  force Fc on the grain, torque -l n×Fc on its Om.

Gravity: a CustomExternalForce -m g·X on the grains in the apply group (force m g: X is
the reference-frame position, and the apply forces are taken as the forces, as the pair
apply bonds are).
"""

from __future__ import annotations

import re
import sys
from typing import TYPE_CHECKING

import numpy as np
import openmm

if TYPE_CHECKING:  # the annotations only
    from typing import Any

    from openmm_gran.contact.law import ContactLaw
    from openmm_gran.engine.backends.base import Dynamics
    from openmm_gran.engine.backends.openmm_backend import OpenMMBackend

#: force groups of the wall passes 1-3 (the pair passes use 1..5)
GROUPS = (20, 21, 22)
ROLES = {"WF": 9, "WR": 10, "WQ": 11}


def backend_ops(*names: str) -> Any:
    """The Lepton helpers of openmm_backend (_Defs, _gated, _write ...) for the passes that
    live beside it (this module and openmm_rolling): openmm_backend is their only user and is
    loaded before them, so they look its helpers up instead of importing it, and the modules
    do not import each other. One name gives the object, several a tuple."""
    mod = sys.modules[__name__.rsplit(".", 1)[0] + ".openmm_backend"]
    return tuple(getattr(mod, n) for n in names) if len(names) > 1 else getattr(mod, names[0])


def count(backend: OpenMMBackend) -> int:
    ws = backend.static.walls
    return 0 if ws is None else len(ws.axis)


def layout(backend: OpenMMBackend, n: int, first: int) -> int:
    """Indices of the WF, WR helpers from particle ``first``; returns their number."""
    nw = count(backend)
    k = first + len(ROLES) * np.arange(n * nw)
    for q, name in enumerate(ROLES):
        backend._index[name] = k + q
    return len(ROLES) * n * nw


def _lep(expr: str, **rename) -> str:
    from openmm_gran.contact.expr import translate

    return translate(expr, "lepton", rename)


def _vec(axis: int, side: float):
    return tuple(repr(float(side)) if c == axis else "0" for c in range(3))


def _branch(D, xg, k: int, axis: int):
    lam = ("lx", "ly", "lz")
    return D.vec("r", [f"{lam[c]}*{xg[c]}" + (f"-wp{k}" if c == axis else "") for c in range(3)])


def kinematics_expression(law: ContactLaw, gate: int, k: int, axis: int, side: float) -> str:
    """Wall pass 1 of wall k. Bond (1 grain X, 2 Om (ψ), 3 WF, 4 WR, 5 WQ): WR = Δ =
    (r - Rb) - l ψ × n, WQ = (h, h_o, |S|) (h_o <= 0 replaced by -1 where a distant
    bridge holds, 0 where none, with cohesion), with friction WF = S + φ×S, S the
    tangential part of the old force where the grain touched, φ = ½(ψ·n) n."""
    _cross, _Defs, _dot, _gated, _write = backend_ops("_cross", "_Defs", "_dot", "_gated", "_write")
    D = _Defs()
    xg, psi, fo, rb, _ = (_gated(D, q, gate) for q in range(1, 6))
    n = _vec(axis, side)
    r = _branch(D, xg, k, axis)
    h = D("h", f"rad-({_dot(r, n)})")
    ho = D("ho", f"rad-({_dot(rb, n)})")
    D("lv", f"rad-0.5*{h}")
    a = [f"(lv*{p})" for p in psi]
    dl = D.vec("dl", [f"(({c}-{b})-{x})" for c, b, x in zip(r, rb, _cross(a, n))])
    if law.cohesive:
        ho = D("hob", f"select(step(-ho),select({_dot(fo, fo)},-1,0),ho)")
    if law.frictionless:
        return D.expression(_write([(dl, 4), ((h, ho, None), 5)]))
    D("toucho", f"select(step(-{ho}),0,1)")
    D("fon", _dot(fo, n))
    s0 = D.vec("sz", [f"(toucho*({f}-fon*{c}))" for f, c in zip(fo, n)])
    D("tw", f"0.5*{_dot(psi, n)}")
    phi = [f"(tw*{c})" for c in n]
    sa = [f"({x}+{y})" for x, y in zip(s0, _cross(phi, s0))]
    sm = f"sqrt({_dot(s0, s0)})"
    return D.expression(_write([(dl, 4), ((h, ho, sm), 5), (sa, 3)]))


def rotation_expression(law: ContactLaw, gate: int, axis: int, side: float) -> str:
    """Wall pass 2 (friction only). Bond (1 WF, 2 WQ), WF = S + φ×S: WF = S' = its
    projection on the plane, its magnitude restored to |S|, times the sub-model's rescale
    where 0 < h and 0 < h_o."""
    _Defs, _dot, _gated, _write, _rescaled = backend_ops(
        "_Defs", "_dot", "_gated", "_write", "_rescaled"
    )
    D = _Defs()
    sa, q = _gated(D, 1, gate), _gated(D, 2, gate)
    h, ho, sm = q
    n = _vec(axis, side)
    D("san", _dot(sa, n))
    s1 = D.vec("sb", [f"({x}-san*{c})" for x, c in zip(sa, n)])
    return D.expression(_write([(_rescaled(D, law, s1, h, ho, sm, "rad"), 1)]))


def force_expression(law: ContactLaw, gate: int, k: int, axis: int, side: float) -> str:
    """Wall pass 3. Bond (1 grain X, 2 WF, 3 WR, 4 WQ), WF = S', WR = Δ: the normal force
    (normal and damping sub-models), the trial tangential force S' - K_T Δ_t and its
    Coulomb cap, cohesion; writes WF = Fc_new, WR = r."""
    _Defs, _dot, _gated, _write, _TINY = backend_ops("_Defs", "_dot", "_gated", "_write", "_TINY")
    _normal_force, _contact_force = backend_ops("_normal_force", "_contact_force")
    D = _Defs()
    xg, sp, dl, q = (_gated(D, i, gate) for i in range(1, 5))
    n = _vec(axis, side)
    r = _branch(D, xg, k, axis)
    h = q[0]
    dn = D("dn", _dot(dl, n))
    fn = _normal_force(D, law, h, dn)
    tang = ["", "", ""]
    if not law.frictionless:
        kt = D("kt", _lep(law.tangential.formula("stiffness")))
        tr = D.vec("tr", [f"({x}-{kt}*({d}-dn*{c}))" for x, d, c in zip(sp, dl, n)])
        D("tr2", _dot(tr, tr))
        D("trm", f"sqrt(max(tr2,{_TINY}))")
        D("fac", f"min(1,mu*{fn}/trm)")
        tang = [f"+{t}*fac" for t in tr]
    fc = _contact_force(D, law, h, q[1], fn, n, tang)
    return D.expression(_write([(fc, 2), (r, 3)]))


def wall_apply_expression(gate: int, axis: int, side: float) -> str:
    """Force and torque of a wall contact: bond (1 grain, 2 Om, 3 WF, 4 WR)."""
    _cross, _Defs, _dot, _gated, _pos = backend_ops("_cross", "_Defs", "_dot", "_gated", "_pos")
    D = _Defs()
    fc, rr = _gated(D, 3, gate), _gated(D, 4, gate)
    n = _vec(axis, side)
    D("h", f"rad-({_dot(rr, n)})")
    D("lv", "select(step(-h),0,rad-0.5*h)")
    t = D.vec("t", _cross(n, fc))
    return D.expression(f"-{_dot(fc, _pos(1))}+lv*{_dot(_pos(2), t)}")


def add_forces(backend: OpenMMBackend, system: openmm.System, gate: int, apply_group: int) -> None:
    """The wall passes, the wall apply bonds and gravity (module docstring)."""
    ws = backend.static.walls
    if ws is None or not ws.active:
        return
    st, law, index = backend.static, backend.law, backend._index
    n, nw = len(st.radius), len(ws.axis)
    g = np.asarray(ws.gravity, float)
    if np.any(g != 0):
        f = openmm.CustomExternalForce("-m*(gx*x+gy*y+gz*z)")
        for name, val in zip(("gx", "gy", "gz"), g):
            f.addGlobalParameter(name, float(val))
        f.addPerParticleParameter("m")
        for q in range(n):
            f.addParticle(q, [float(st.mass[q])])
        f.setForceGroup(apply_group)
        system.addForce(f)
    coh = ("cf", "ca", "cd") if law.cohesive else ()
    globals_ = {
        "lx": 1.0,
        "ly": 1.0,
        "lz": 1.0,
        "mu": float(st.friction),
        "zeta": float(st.damping_ratio),
        "gdt": float(st.dt),
    }
    for k in range(nw):
        a, s = int(ws.axis[k]), float(ws.side[k])
        slot = np.arange(n) * nw + k
        part = {"X": np.arange(n), "Om": n + np.arange(n)}
        part.update({name: index[name][slot] for name in ROLES})
        passes = [
            (
                kinematics_expression(law, gate, k, a, s),
                ("X", "Om", "WF", "WR", "WQ"),
                GROUPS[0],
                ("rad",),
            ),
            (
                force_expression(law, gate, k, a, s),
                ("X", "WF", "WR", "WQ"),
                GROUPS[2],
                ("rad", "kh", "at", "ms") + coh,
            ),
            (wall_apply_expression(gate, a, s), ("X", "Om", "WF", "WR"), apply_group, ("rad",)),
        ]
        if not law.frictionless:
            passes.append((rotation_expression(law, gate, a, s), ("WF", "WQ"), GROUPS[1], ("rad",)))
        for expr, roles_, group, params in passes:
            f = openmm.CustomCompoundBondForce(len(roles_), expr)
            for name, value in dict(globals_, **{f"wp{k}": 0.0}).items():
                if re.search(rf"\b{name}\b", expr):
                    f.addGlobalParameter(name, value)
            for p in params:
                f.addPerBondParameter(p)
            vals = np.stack([getattr(ws, p)[:, k] for p in params], axis=1).tolist()
            parts = np.stack([part[r] for r in roles_], axis=1).tolist()
            for pp, v in zip(parts, vals):
                f.addBond(pp, v)
            f.setForceGroup(group)
            system.addForce(f)


def add_motion(backend: OpenMMBackend, it: openmm.CustomIntegrator) -> None:
    """Integrator: the walls' velocities (globals wv<k>) and wp<k> += wv<k> dt."""
    for k in range(count(backend)):
        it.addGlobalVariable(f"wv{k}", 0.0)
        it.addComputeGlobal(f"wp{k}", f"wp{k}+wv{k}*dt")


def add_assignment(backend: OpenMMBackend, it: openmm.CustomIntegrator) -> None:
    """Integrator: each wall pass's values into the helpers it writes (after the pair
    passes)."""
    ws = backend.static.walls
    if ws is None or not len(ws.axis):
        return
    frictionless = backend.law.frictionless
    written = [
        ("WR", "WQ") if frictionless else ("WR", "WQ", "WF"),
        () if frictionless else ("WF",),
        ("WF", "WR"),
    ]
    for group, roles_ in zip(GROUPS, written):
        if roles_:
            w = "+".join(f"delta(role-{ROLES[r]})" for r in roles_)
            it.addComputePerDof("x", f"select({w}, f{group}, x)")


def roles(backend: OpenMMBackend, role: np.ndarray) -> None:
    for name, code in ROLES.items():
        if name in backend._index:
            role[backend._index[name]] = code


def push(backend: OpenMMBackend, dyn: Dynamics, pos: np.ndarray) -> None:
    """Wall history into the helpers' positions, positions and velocities into the
    Context and the integrator."""
    nw = count(backend)
    if nw == 0:
        return
    n = backend.n
    pos[backend._index["WF"]] = np.asarray(dyn.wall_fc, float).reshape(n * nw, 3)
    pos[backend._index["WR"]] = np.asarray(dyn.wall_rb, float).reshape(n * nw, 3)


def push_parameters(backend: OpenMMBackend, dyn: Dynamics) -> None:
    for k in range(count(backend)):
        backend.context.setParameter(f"wp{k}", float(dyn.wall_position[k]))
        backend.integrator.setGlobalVariableByName(f"wv{k}", float(dyn.wall_velocity[k]))


def pull(backend: OpenMMBackend, pos: np.ndarray) -> dict:
    """The walls' fields of Dynamics from the Context."""
    nw = count(backend)
    if nw == 0:
        return {}
    n = backend.n
    return {
        "wall_position": np.array([backend.context.getParameter(f"wp{k}") for k in range(nw)]),
        "wall_velocity": np.array(
            [backend.integrator.getGlobalVariableByName(f"wv{k}") for k in range(nw)]
        ),
        "wall_fc": np.array(pos[backend._index["WF"]]).reshape(n, nw, 3),
        "wall_rb": np.array(pos[backend._index["WR"]]).reshape(n, nw, 3),
    }
