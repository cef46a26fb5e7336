"""Normal viscous damping, a fraction zeta of the critical damping of the contact.

F_d = -2 zeta sqrt(m* K_N) dh/dt (N), evaluated with the normal displacement of the step:
-2 zeta sqrt(m* K_N) Delta_n / dt [Roux-review, Sect. 2]. The total repulsive normal force
max(F_el + F_d, 0) never makes a contact tensile.

With the Hertz law and this damping the coefficient of restitution e of a binary collision
does not depend on the impact velocity (the equation of motion of h scales out), so zeta
and e are in one-to-one correspondence: `restitution_coefficient(zeta)` integrates the
dimensionless collision, `damping_ratio_from_restitution(e)` inverts it. YADE and LAMMPS
users think in e; the engine stores zeta.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

from .base import SubModel


@dataclass
class Viscous(SubModel):
    name: str = "viscous"
    parameters: dict = field(default_factory=lambda: {
        "damping_ratio": ("-", "fraction zeta of the critical damping 2 sqrt(m* K_N)")})
    formulas: dict = field(default_factory=lambda: {
        "force": "-2*zeta*sqrt(ms*kn)*dn/gdt",
    })
    stiffness: str = "none (no static stiffness)"


@lru_cache(maxsize=256)
def restitution_coefficient(zeta: float) -> float:
    """Coefficient of restitution of a Hertz contact with damping ratio ``zeta``.

    Dimensionless collision: h'' = -(h^1.5 + 2 zeta h^0.25 h') (unit reduced mass, unit
    k_H... the velocity scale drops out), h(0) = 0, h'(0) = 1; e = -h'(t_end) at the end of
    the contact, which ends when the total normal force vanishes (F_el + F_d = 0, the force
    is never tensile) or when h returns to 0.
    """
    if zeta < 0 or not math.isfinite(zeta):
        raise ValueError(f"damping ratio must be finite and >= 0, got {zeta}")
    if zeta == 0:
        return 1.0
    import numpy as np
    from scipy.integrate import solve_ivp

    def rhs(t, y):
        h, v = y
        hp = max(h, 0.0)
        # K_N = 1.5 hp^0.5 with k_H = 1 and m* = 1: 2 zeta sqrt(K_N) = 2 zeta sqrt(1.5) hp^0.25
        f = hp ** 1.5 + 2.0 * zeta * math.sqrt(1.5) * hp ** 0.25 * v
        return [v, -max(f, 0.0)]

    def force_zero(t, y):
        hp = max(y[0], 0.0)
        return hp ** 1.5 + 2.0 * zeta * math.sqrt(1.5) * hp ** 0.25 * y[1] if t > 1e-9 else 1.0
    force_zero.terminal, force_zero.direction = True, -1

    def separated(t, y):
        return y[0] if t > 1e-9 else 1.0
    separated.terminal, separated.direction = True, -1
    sol = solve_ivp(rhs, (0.0, 100.0), [0.0, 1.0], events=(force_zero, separated),
                    rtol=1e-11, atol=1e-13, max_step=0.01)
    ends = [ev for ev in sol.t_events if len(ev)]
    if not ends:
        raise RuntimeError(f"collision with damping ratio {zeta} did not end")
    # after the force vanishes the grains separate at constant velocity
    y_end = sol.y[:, -1]
    return float(-y_end[1]) if np.isfinite(y_end[1]) else 0.0


def damping_ratio_from_restitution(e: float) -> float:
    """The damping ratio zeta giving a Hertz collision the restitution coefficient ``e``
    (0 < e <= 1; e = 1 -> zeta = 0)."""
    if not (0.0 < e <= 1.0):
        raise ValueError(f"coefficient of restitution must lie in (0, 1], got {e}")
    if e == 1.0:
        return 0.0
    from scipy.optimize import brentq

    hi = 1.0
    while restitution_coefficient(hi) > e:
        hi *= 2.0
        if hi > 1e3:
            raise ValueError(f"coefficient of restitution {e} is below what viscous damping "
                             "of a Hertz contact can give")
    return float(brentq(lambda z: restitution_coefficient(z) - e, 0.0, hi, xtol=1e-12))
