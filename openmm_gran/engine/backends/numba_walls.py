"""The grain-wall contacts and gravity of the Numba step (docs/ENGINE.md "Walls").

`source(law, sc)` returns the Python source of ``_walls``, pasted into the generated
kernel module of :mod:`openmm_gran.engine.backends.numba_kernel` (its ``_advance`` calls it after
the sums per grain of every step, when the run has walls or gravity). The contact is the
grain-grain contact update of the template with the wall as the "i" side of infinite
radius and mass: the normal n = side e_axis is constant, the branch vector is
r = x - position e_axis, the lever arm of the grain is R - h/2 and the wall has none, the
wall's rotation is 0 (the objectivity rotation of the tangential force is then the twist
½(ψ·n) n of the grain alone). Formulas: those of the sub-models, at R* = R, m* = m.

Unlike the pair pass it is scalar code with branches (W is a handful of walls): a
``prange`` over the grains, each grain's walls in ascending order, then gravity, and the
energy terms of each grain in its own row, summed in a fixed order by the caller: the same
bits with any number of threads.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from openmm_gran.engine.backends.kernel_slots import (
    TANGENTIAL_CORE,
    TANGENTIAL_ENERGY_OLD,
    fill_contact_blocks,
    indent,
    normal_slots,
)

if TYPE_CHECKING:  # the annotations only
    from collections.abc import Callable

    from openmm_gran.contact.law import ContactLaw

WALL_TEMPLATE = r'''

@nb.njit(cache=True, error_model="numpy", parallel=True)
def _walls(x, x_old, psi, force, torque, mass, fixed, gravity, waxis, wside, wpos, wold,
           wfc, wrb, wkh, wat, wms, wrad, wcf, wca, wcd, mu, zeta, dt, esum):
    """Add to force and torque (after the sums per grain) the contact forces of the walls and the
    weight m g of every grain; update the (grain, wall) history wfc, wrb (N, W, 3) in
    place. esum[g] = (dissipation, work of the walls, work of gravity) of grain g over the
    step (J)."""
    W = waxis.shape[0]
    gx = gravity[0]
    gy = gravity[1]
    gz = gravity[2]
    for g in nb.prange(x.shape[0]):
        diss = 0.0
        work = 0.0
        for w in range(W):
            a = waxis[w]
            sd = wside[w]
            nx = sd if a == 0 else 0.0
            ny = sd if a == 1 else 0.0
            nz = sd if a == 2 else 0.0
            rx = x[g, 0] - (wpos[w] if a == 0 else 0.0)
            ry = x[g, 1] - (wpos[w] if a == 1 else 0.0)
            rz = x[g, 2] - (wpos[w] if a == 2 else 0.0)
            rbx = wrb[g, w, 0]
            rby = wrb[g, w, 1]
            rbz = wrb[g, w, 2]
            fox = wfc[g, w, 0]
            foy = wfc[g, w, 1]
            foz = wfc[g, w, 2]
            R = wrad[g, w]
            kh = wkh[g, w]
            at = wat[g, w]
            msw = wms[g, w]
            cf = wcf[g, w]
            ca = wca[g, w]
            cd = wcd[g, w]
            h = R - (rx * nx + ry * ny + rz * nz)
            h_o = R - (rbx * nx + rby * ny + rbz * nz)
            touch_o = h_o > 0.0
            bridged_o = touch_o or (fox * fox + foy * foy + foz * foz) > 0.0
            fdn = fox * nx + foy * ny + foz * nz
            s0x = fox - fdn * nx if touch_o else 0.0
            s0y = foy - fdn * ny if touch_o else 0.0
            s0z = foz - fdn * nz if touch_o else 0.0
            contact = h > 0.0
            hc = h if contact else 0.0
            # stored energy at the last step (the state's h_o, S)
            e_old = 0.0
            if touch_o:
                e_old = @@NORMAL_ENERGY_OLD@@
                @@TANGENTIAL_ENERGY_OLD@@
            @@COHESION_ENERGY_OLD@@
            # relative displacement of the grain's contact point x - l n w.r.t. the wall's
            lj = R - 0.5 * h
            cx, cy, cz = _cross(lj * psi[g, 0], lj * psi[g, 1], lj * psi[g, 2], nx, ny, nz)
            dx = rx - rbx - cx
            dy = ry - rby - cy
            dz = rz - rbz - cz
            f_el = @@NORMAL_FORCE@@
            kn = @@NORMAL_STIFFNESS@@
            dn = dx * nx + dy * ny + dz * nz
            dtx = dx - dn * nx
            dty = dy - dn * ny
            dtz = dz - dn * nz
            f_d = @@DAMPING_FORCE@@
            f_n = f_el + f_d
            f_n = 0.0 if f_n < 0.0 else f_n
            f_n = f_n if contact else 0.0
            e_new = @@NORMAL_ENERGY@@
            e_new = e_new if contact else 0.0
            sx = 0.0
            sy = 0.0
            sz = 0.0
            @@TANGENTIAL@@
            fcoh = 0.0
            @@COHESION@@
            fx = (f_n + fcoh) * nx + sx
            fy = (f_n + fcoh) * ny + sy
            fz = (f_n + fcoh) * nz + sz
            wfc[g, w, 0] = fx
            wfc[g, w, 1] = fy
            wfc[g, w, 2] = fz
            wrb[g, w, 0] = rx
            wrb[g, w, 1] = ry
            wrb[g, w, 2] = rz
            diss += -0.5 * ((fox + fx) * dx + (foy + fy) * dy + (foz + fz) * dz) \
                - (e_new - e_old)
            # work of the wall on the grain: the force times the wall's displacement
            dw = wpos[w] - wold[w]
            fa = (fox + fx) if a == 0 else ((foy + fy) if a == 1 else (foz + fz))
            work += 0.5 * fa * dw
            force[g, 0] += fx
            force[g, 1] += fy
            force[g, 2] += fz
            tx, ty, tz = _cross(nx, ny, nz, fx, fy, fz)
            ljt = lj if contact else 0.0
            torque[g, 0] -= ljt * tx
            torque[g, 1] -= ljt * ty
            torque[g, 2] -= ljt * tz
        m = mass[g]
        force[g, 0] += m * gx
        force[g, 1] += m * gy
        force[g, 2] += m * gz
        esum[g, 0] = diss
        esum[g, 1] = work
        esum[g, 2] = m * (gx * (x[g, 0] - x_old[g, 0]) + gy * (x[g, 1] - x_old[g, 1])
                          + gz * (x[g, 2] - x_old[g, 2]))
'''

#: the tangential force of a wall contact (the pair block with psi_i = 0, n_o = n)
_TANGENTIAL = r"""
if contact and mu > 0.0:
    kt = @@KT@@
    tw = 0.5 * (psi[g, 0] * nx + psi[g, 1] * ny + psi[g, 2] * nz)
    qx, qy, qz = _cross(tw * nx, tw * ny, tw * nz, s0x, s0y, s0z)
    @@TANGENTIAL_CORE@@
    sx = trx * fac
    sy = try_ * fac
    sz = trz * fac
    e_new += (sx * sx + sy * sy + sz * sz) / (2.0 * kt)
"""

_TANGENTIAL = _TANGENTIAL.replace("@@TANGENTIAL_CORE@@", indent(TANGENTIAL_CORE, 4))
_TANGENTIAL_ENERGY_OLD = TANGENTIAL_ENERGY_OLD

_COHESION_ENERGY_OLD = r"""
if touch_o:
    e_old += @@COH_CONTACT_ENERGY_OLD@@
elif bridged_o and -h_o < cd:
    g_o = -h_o
    e_old += @@COH_DISTANT_ENERGY_OLD@@
"""

_COHESION = r"""
gap = -h
if contact:
    fcoh = @@COH_CONTACT_FORCE@@
    e_new += @@COH_CONTACT_ENERGY@@
elif bridged_o and gap < cd:
    fcoh = @@COH_DISTANT_FORCE@@
    e_new = @@COH_DISTANT_ENERGY@@
"""


def source(law: ContactLaw, sc: Callable[..., str]) -> str:
    """The source of ``_walls`` for ``law``'s variant; ``sc(expr, **rename)`` translates a
    sub-model formula to scalar Python (numba_kernel.source)."""
    body = fill_contact_blocks(
        WALL_TEMPLATE,
        law,
        sc,
        (_TANGENTIAL, _TANGENTIAL_ENERGY_OLD, _COHESION, _COHESION_ENERGY_OLD),
        12,
        {
            "contact_force": {"h": "hc"},
            "contact_energy": {"h": "hc"},
            "distant_force": {"g": "gap"},
            "distant_energy": {"g": "gap"},
        },
    )
    rep = normal_slots(law, sc, "msw")
    for k, v in rep.items():
        body = body.replace(f"@@{k}@@", v)
    return body
