"""Rolling (LAMMPS' ``rolling sds``) and twisting (``twisting marshall | sds``) resistance in
the OpenMM backend: the Lepton passes of docs/ENGINE.md steps 8-10, the same definitions as
the Numba kernel's rolling slots (numba_kernel._ROLL, _TWIST) and numpy_law.rolling_update.

Three helper particles per pair, only in the variants with rolling or twisting (their
positions hold the numbers, as the tangential history F, R does):

* W: the rolling displacement u_r (m), the history carried between steps and chunks;
* M: scratch n̄_L = -(n + n_o)/2 (written in the kinematics group, where R still holds the
  branch vector of the last step), then the moment on i (rolling + twisting, N m) that the
  apply pass adds to the torques (+M on i, -M on j);
* T: (θ, F_crit, M_t): the twist angle (rad, the history), LAMMPS' Fncrit (N, written by the
  force pass) and the twisting moment (N m, scratch).

Passes (force groups, ENGINE.md notation; written particles in brackets), the gated reads of
openmm_backend:

* in the kinematics group: (R, N, M) -> [M] n̄_L;
* in the force group: the force pass also reads T and writes [T] (θ, F_crit, 0);
* carry (a new group): rolling (Om_i, Om_j, N, M, W, T) -> [W] u_r carried with the contact
  and incremented by Δu = R* ψ_r × n̄_L; twisting (Om_i, Om_j, M, Q, T) -> [T] (θ, F_crit, M_t)
  with the cap;
* moment (a new group): (Om_i, Om_j, N, Q, M, W, T) -> the rolling force F_r with its cap,
  [W] u_r, [M] R* n_L × F_r + M_t n_L.

Cut into these pieces so that Lepton's expanded trees stay small (compile time, see
openmm_backend). The moment group recomputes Δu from ψ and n̄_L (the same formula, the same
numbers) instead of storing it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from openmm_gran.engine.backends.openmm_walls import backend_ops as _ops

if TYPE_CHECKING:  # the annotations only
    from openmm_gran.contact.law import ContactLaw
    from openmm_gran.state.state import ContactModel

#: the global parameters of the rolling and twisting passes and the ContactModel fields
#: that give them (mu and gdt come with the other passes' globals)
GLOBALS = {
    "kr": "rolling_stiffness",
    "gr": "rolling_damping",
    "mur": "rolling_friction",
    "plen": "rolling_length",
    "ktw": "twisting_stiffness",
    "gtw": "twisting_damping",
    "mutw": "twisting_friction",
}

#: helper particles of a pair with rolling or twisting, after openmm_backend's F, R, N, Q
ROLES = ("W", "M", "T")


def global_values(model: ContactModel) -> dict:
    """The values of `GLOBALS` for a ContactModel."""
    return {k: float(getattr(model, f)) for k, f in GLOBALS.items()}


def midnormal_expression(gate: int = 600) -> str:
    """Bond (1 R, 2 N, 3 M) in the kinematics group: M = n̄_L = -(n + n_o)/2 (LAMMPS' nx
    over the step), n_o = Rb/|Rb| (0 where Rb = 0)."""
    _Defs, _gated, _write, _old_normal = _ops("_Defs", "_gated", "_write", "_old_normal")
    D = _Defs()
    rb, n, _m = (_gated(D, k, gate) for k in range(1, 4))
    no = _old_normal(D, rb)
    ml = [f"(-0.5*({c}+{o}))" for c, o in zip(n, no)]
    return D.expression(_write([(ml, 3)]))


def _rel_rotation(D, psi_i, psi_j, ml):
    """ψ_r = ψ_i - ψ_j, R* and Δu = R* ψ_r × n̄_L (definitions w*, rstar, du*)."""
    _cross = _ops("_cross")
    w = D.vec("w", [f"({a}-{b})" for a, b in zip(psi_i, psi_j)])
    D("rstar", "ri*rj/(ri+rj)")
    return w, D.vec("du", [f"(rstar*{c})" for c in _cross(w, ml)])


def carry_expression(gate: int = 600) -> str:
    """Rolling, bond (1 Om_i, 2 Om_j, 3 N, 4 M, 5 W, 6 T), per bond (ri, rj): u_r carried
    with the contact (projected on the tangent plane and rescaled to its length where
    |u_r·n| k_roll > 1e-10 F_r,crit), then u_r += Δu; writes W."""
    _Defs, _gated, _write, _dot = _ops("_Defs", "_gated", "_write", "_dot")
    D = _Defs()
    psi_i, psi_j, n, ml, u, t = (_gated(D, k, gate) for k in range(1, 7))
    _, du = _rel_rotation(D, psi_i, psi_j, ml)
    D("frc", f"(mur+plen/rstar)*{t[1]}")
    D("ud", _dot(u, n))
    pu = D.vec("pu", [f"({a}-ud*{c})" for a, c in zip(u, n)])
    D("um2", _dot(u, u))
    D("pm2", _dot(pu, pu))
    D("sc", "select(pm2,sqrt(um2/pm2),0)")
    D("fru", "select(step(1e-10*frc-abs(ud)*kr),0,1)")
    out = [f"(select(fru,{p}*sc,{a})+{d})" for p, a, d in zip(pu, u, du)]
    return D.expression(_write([(out, 5)]))


def twist_expression(law: ContactLaw, gate: int = 600) -> str:
    """Twisting, bond (1 Om_i, 2 Om_j, 3 M, 4 Q, 5 T), per bond (ri, rj, kh, at): θ += Δθ,
    Δθ = ψ_r·n̄_L, M_t = -k_t θ - γ_t ω_T, capped at μ_t F_crit; writes T = (θ, F_crit, M_t),
    θ and M_t 0 where apart. k_t, γ_t, μ_t: sds (globals) or marshall (contact radius)."""
    _Defs, _gated, _write, _dot = _ops("_Defs", "_gated", "_write", "_dot")
    D = _Defs()
    psi_i, psi_j, ml, q, t = (_gated(D, k, gate) for k in range(1, 6))
    w, _ = _rel_rotation(D, psi_i, psi_j, ml)
    D("touch", f"select(step(-{q[0]}),0,1)")
    _twist_constants(D, law, q[0])
    D("dth", _dot(w, ml))
    D("om", "dth/gdt")
    D("th1", f"{t[0]}+dth")
    D("mt1", "-(kt_*th1)-gt_*om")
    D("sg", "step(om)-step(-om)")
    D("mtc", f"mt_*{t[1]}")
    D("ovt", "select(step(mtc-abs(mt1)),0,1)")
    D("th", "select(ovt,select(step(-kt_),0,(mtc*sg-gt_*om)/kt_),th1)")
    D("mt", "select(ovt,-(mtc*sg),mt1)")
    return D.expression(_write([(("select(touch,th,0)", t[1], "select(touch,mt,0)"), 5)]))


def _twist_constants(D, law, h: str) -> None:
    """kt_, gt_, mt_ of the twisting sub-model (contact/twisting.py)."""
    if law.twisting.name == "sds":
        D("kt_", "ktw")
        D("gt_", "gtw")
        D("mt_", "mutw")
        return
    from openmm_gran.contact.twisting import marshall_ktang

    _lep = _ops("_lep")
    D("hs", f"select(touch,{h},1)")
    D("kn", _lep(law.normal.formula("stiffness"), h="hs"))
    D("a_c", f"sqrt(select(touch,{h},0)*rstar)")
    D("kta", f"select(step(-a_c),0,{_lep(marshall_ktang(law.tangential.name), a='a_c')})")
    D("kt_", _lep(law.twisting.formula("stiffness"), ktang="kta", a="a_c"))
    D("gt_", "0")
    D("mt_", _lep(law.twisting.formula("cap"), a="a_c"))


def moment_expression(law: ContactLaw, gate: int = 600) -> str:
    """Bond (1 Om_i, 2 Om_j, 3 N, 4 Q, 5 M, 6 W, 7 T), per bond (ri, rj): with rolling the
    force F_r = -k_roll u_r - γ_roll Δu/dt, capped at F_r,crit = μ_roll F_crit (u_r then
    -(F_r + γ_roll v_rl)/k_roll), W = u_r (0 where apart); M = -R* n × F_r - M_t n, the
    moment on i (n_L = -n)."""
    _Defs, _gated, _write, _dot, _cross = _ops("_Defs", "_gated", "_write", "_dot", "_cross")
    D = _Defs()
    psi_i, psi_j, n, q, ml, u, t = (_gated(D, k, gate) for k in range(1, 8))
    twist = [f"-{t[2]}*{c}" for c in n] if law.twisting.active else ["", "", ""]
    if not law.rolling.active:
        return D.expression(_write([([f"(-({t[2]}*{c}))" for c in n], 5)]))
    _, du = _rel_rotation(D, psi_i, psi_j, ml)
    D("touch", f"select(step(-{q[0]}),0,1)")
    D("frc", f"(mur+plen/rstar)*{t[1]}")
    v = D.vec("v", [f"({d}/gdt)" for d in du])
    fr = D.vec("fr", [f"(-(kr*{a})-gr*{b})" for a, b in zip(u, v)])
    D("fm2", _dot(fr, fr))
    D("over", "select(step(frc*frc-fm2),0,1)")
    D("nzu", f"select({_dot(u, u)},1,0)")
    D("fs", "select(over,select(nzu,frc/sqrt(fm2),0),1)")
    un = [
        f"select(touch,select(over*nzu,(-(fs*{f})-gr*{b})/kr,{a}),0)" for f, b, a in zip(fr, v, u)
    ]
    frf = D.vec("frf", [f"select(touch,{f}*fs,0)" for f in fr])
    m = [f"(-(rstar*{c}){tw})" for c, tw in zip(_cross(n, frf), twist)]
    return D.expression(_write([(un, 6), (m, 5)]))


def bonds(law: ContactLaw, gate: int) -> dict:
    """The rolling/twisting bonds: {"kinematics": [...], "carry": [...], "moment": [...]},
    each (expression, bond roles, roles written, per-bond parameters)."""
    carry = []
    if law.rolling.active:
        carry.append(
            (carry_expression(gate), ("Omi", "Omj", "N", "M", "W", "T"), ("W",), ("ri", "rj"))
        )
    if law.twisting.active:
        carry.append(
            (
                twist_expression(law, gate),
                ("Omi", "Omj", "M", "Q", "T"),
                ("T",),
                ("ri", "rj", "kh", "at"),
            )
        )
    return {
        "kinematics": [(midnormal_expression(gate), ("R", "N", "M"), ("M",), ())],
        "carry": carry,
        "moment": [
            (
                moment_expression(law, gate),
                ("Omi", "Omj", "N", "Q", "M", "W", "T"),
                ("W", "M") if law.rolling.active else ("M",),
                ("ri", "rj"),
            )
        ],
    }
