"""Normal viscous damping, a fraction zeta of the critical damping of the contact.

F_d = -2 zeta sqrt(m* K_N) dh/dt (N), evaluated with the normal displacement of the step:
-2 zeta sqrt(m* K_N) Delta_n / dt [Roux-review, Sect. 2]. The total repulsive normal force
max(F_el + F_d, 0) never makes a contact tensile.

With the Hertz law and this damping the coefficient of restitution e of a binary collision
does not depend on the impact velocity (the equation of motion of h scales out), so zeta
and e are in one-to-one correspondence: `restitution_coefficient(zeta)` integrates the
dimensionless collision, `damping_ratio_from_restitution(e)` inverts it. YADE and LAMMPS
users think in e; the engine stores zeta.

With the linear normal law (constant K_N) the collision is a damped oscillator,
h'' + 2 zeta w h' + w^2 h = 0 with w = sqrt(K_N/m*), and e has a closed form
(`linear_restitution_coefficient`). Because the total normal force is never tensile, the
contact force vanishes at the inflection point h'' = 0 (while h > 0), not when h returns to
0: with beta = zeta/sqrt(1 - zeta^2) the force lasts t_F = (pi - 2 arctan beta)/w_d,
w_d = w sqrt(1 - zeta^2), and e = exp(-beta (pi - 2 arctan beta)) (derived in the
docstring of tests/test_2d_engine.py; the result of Schwager & Poeschel, Granular Matter
2007, for the linear dashpot without tension); the grains then separate at constant
velocity. The textbook values
t = pi/w_d, e = exp(-zeta pi/sqrt(1 - zeta^2)) belong to a dashpot allowed to pull, and
coincide with these to first order in zeta. `restitution(zeta, normal)` and
`damping_ratio(e, normal)` dispatch on the normal sub-model.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import lru_cache

from openmm_gran.contact.base import Param, SubModel, non_negative


@dataclass
class Viscous(SubModel):
    """Viscous normal damping: F_d = -2 zeta sqrt(m* K_N) dn/dt (N), opposing the normal
    relative motion, with zeta = ``damping_ratio`` (-) the fraction of the critical damping,
    m* (kg), K_N (N/m) and dn the normal relative displacement of the step (m)."""

    name: str = "viscous"
    params: tuple = (
        Param(
            "damping_ratio",
            "-",
            0.0,
            "fraction zeta of the critical damping 2 sqrt(m* K_N)",
            non_negative,
            "be >= 0",
        ),
    )
    formulas: dict = field(
        default_factory=lambda: {
            "force": "-2*zeta*sqrt(ms*kn)*dn/gdt",
        }
    )
    stiffness: str = "none (no static stiffness)"


@lru_cache(maxsize=256)
def restitution_coefficient(zeta: float) -> float:
    """Coefficient of restitution (-) of a Hertz contact with damping ratio ``zeta`` (-).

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
        f = hp**1.5 + 2.0 * zeta * math.sqrt(1.5) * hp**0.25 * v
        return [v, -max(f, 0.0)]

    def force_zero(t, y):
        hp = max(y[0], 0.0)
        return hp**1.5 + 2.0 * zeta * math.sqrt(1.5) * hp**0.25 * y[1] if t > 1e-9 else 1.0

    force_zero.terminal, force_zero.direction = True, -1

    def separated(t, y):
        return y[0] if t > 1e-9 else 1.0

    separated.terminal, separated.direction = True, -1
    sol = solve_ivp(
        rhs,
        (0.0, 100.0),
        [0.0, 1.0],
        events=(force_zero, separated),
        rtol=1e-11,
        atol=1e-13,
        max_step=0.01,
    )
    ends = [ev for ev in sol.t_events if len(ev)]
    if not ends:
        raise RuntimeError(f"collision with damping ratio {zeta} did not end")
    # after the force vanishes the grains separate at constant velocity
    y_end = sol.y[:, -1]
    return float(-y_end[1]) if np.isfinite(y_end[1]) else 0.0


def damping_ratio_from_restitution(e: float, normal: str = "hertz") -> float:
    """The damping ratio zeta giving a binary collision with the normal sub-model
    ``normal`` ("hertz" or "linear") the restitution coefficient ``e`` (0 < e <= 1;
    e = 1 -> zeta = 0)."""
    if not (0.0 < e <= 1.0):
        raise ValueError(f"coefficient of restitution must lie in (0, 1], got {e}")
    if e == 1.0:
        return 0.0
    from scipy.optimize import brentq

    f = restitution_function(normal)
    hi = 1.0
    while f(hi) > e:
        hi *= 2.0
        if hi > 1e3:
            raise ValueError(
                f"coefficient of restitution {e} is below what viscous damping "
                f"of a {normal} contact can give"
            )
    return float(brentq(lambda z: f(z) - e, 0.0, hi, xtol=1e-12))


def linear_restitution_coefficient(zeta: float) -> float:
    """Coefficient of restitution (-) of a linear (constant K_N) contact with damping ratio
    ``zeta`` (-) and a normal force that is never tensile (module docstring):
    e = exp(-2 arctan(y)/y) with y = sqrt(1 - zeta^2)/zeta, i.e.
    exp(-beta (pi - 2 arctan beta)), beta = zeta/sqrt(1 - zeta^2), for zeta < 1; e^-2 at
    zeta = 1; exp(-2 artanh(x)/x), x = sqrt(zeta^2 - 1)/zeta, above (overdamped)."""
    if zeta < 0 or not math.isfinite(zeta):
        raise ValueError(f"damping ratio must be finite and >= 0, got {zeta}")
    if zeta == 0:
        return 1.0
    if zeta < 1.0:
        y = math.sqrt(1.0 - zeta * zeta) / zeta
        return math.exp(-2.0 * math.atan(y) / y)
    if zeta == 1.0:
        return math.exp(-2.0)
    x = math.sqrt(zeta * zeta - 1.0) / zeta
    return math.exp(-2.0 * math.atanh(x) / x)


def linear_force_duration(zeta: float, stiffness: float, reduced_mass: float) -> float:
    """Duration (s) of the repulsive contact force of a linear collision (until the
    inflection point where K_N h + damping force = 0): (pi - 2 arctan beta)/w_d for
    zeta < 1 (module docstring); w = sqrt(K_N/m*) (K_N in N/m, m* in kg)."""
    w = math.sqrt(stiffness / reduced_mass)
    if zeta < 1.0:
        beta = zeta / math.sqrt(1.0 - zeta * zeta)
        return (math.pi - 2.0 * math.atan(beta)) / (w * math.sqrt(1.0 - zeta * zeta))
    raise ValueError(f"force duration implemented for zeta < 1, got {zeta}")


def restitution_function(normal: str) -> Callable[[float], float]:
    """e(zeta) of the normal sub-model ``normal`` ("hertz": integrated, "linear": closed
    form)."""
    try:
        return {"hertz": restitution_coefficient, "linear": linear_restitution_coefficient}[normal]
    except KeyError:
        raise ValueError(f"no restitution relation for normal model {normal!r}") from None
