"""The contact-law slots that the Numba templates share: the pair pass (numba_kernel) and
the grain-wall pass (numba_walls) are filled from the same sub-model formulas, each with
its own blocks, indentation and reduced-mass expression."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the annotations only
    from collections.abc import Callable

    from openmm_gran.contact.law import ContactLaw


#: the tangential update that the pair and wall templates share (docs/ENGINE.md): the spring
#: s0 carried by the rotation q = p x s0 of the contact (p computed by each template: the
#: pair's from both normals and spins, the wall's from the grain's spin alone), projected on
#: the tangent plane, its magnitude |s0| restored times the unloading rescale, the trial
#: force tr and the Coulomb factor fac; kt, mu, f_n, dt* and touch_o come from the template
TANGENTIAL_CORE = r"""
s1x = s0x + qx
s1y = s0y + qy
s1z = s0z + qz
sn = s1x * nx + s1y * ny + s1z * nz
s1x -= sn * nx
s1y -= sn * ny
s1z -= sn * nz
# restore the magnitude |S| (k), times the unloading rescale
s1_2 = s1x * s1x + s1y * s1y + s1z * s1z
k = math.sqrt((s0x * s0x + s0y * s0y + s0z * s0z) / s1_2) if s1_2 > 0.0 else 0.0
k = k * (@@RESCALE@@) if touch_o else k
trx = s1x * k - kt * dtx
try_ = s1y * k - kt * dty
trz = s1z * k - kt * dtz
tr2 = trx * trx + try_ * try_ + trz * trz
cap = mu * f_n
# Coulomb test on the squared norms (tr2 > cap^2 >= 0: no division by zero)
fac = cap / math.sqrt(tr2) if tr2 > cap * cap else 1.0
"""

#: the tangential spring energy of the last step (both templates)
TANGENTIAL_ENERGY_OLD = r"""
if mu > 0.0:
    kn_o = @@NORMAL_STIFFNESS_OLD@@
    e_old += (s0x * s0x + s0y * s0y + s0z * s0z) / (2.0 * (@@KT_OLD@@))
"""


def indent(block: str, spaces: int) -> str:
    """``block`` (stripped of its outer newlines) with every line after the first indented."""
    lines = block.strip("\n").splitlines()
    return ("\n" + " " * spaces).join(lines)


def fill_contact_blocks(
    body: str,
    law: ContactLaw,
    sc: Callable[..., str],
    blocks: tuple[str, str, str, str],
    spaces: int,
    cohesion_renames: dict | None = None,
) -> str:
    """Fill @@TANGENTIAL@@, @@TANGENTIAL_ENERGY_OLD@@, @@COHESION@@ and
    @@COHESION_ENERGY_OLD@@ of ``body`` from ``blocks`` = (tangential, tangential energy
    of the last step, cohesion, cohesion energy of the last step) and the law's formulas
    (``sc(expr, **rename)``: a formula in scalar Python); "pass" where the sub-model is off.
    The tangential block is indented by ``spaces``, its old energy by ``spaces`` + 4, the
    cohesion blocks by ``spaces``; ``cohesion_renames``: per cohesion formula, its renames."""
    tang_t, tang_old_t, coh_t, coh_old_t = blocks
    N = law.normal
    if law.tangential.active:
        T = law.tangential
        tang = tang_t.replace("@@KT@@", sc(T.formula("stiffness"))).replace(
            "@@RESCALE@@", sc(T.formula("rescale"), h="hc", ho="h_o")
        )
        old = tang_old_t.replace(
            "@@NORMAL_STIFFNESS_OLD@@", sc(N.formula("stiffness"), h="h_o")
        ).replace("@@KT_OLD@@", sc(T.formula("energy_coefficient"), kn="kn_o"))
        body = body.replace("@@TANGENTIAL@@", indent(tang, spaces))
        body = body.replace("@@TANGENTIAL_ENERGY_OLD@@", indent(old, spaces + 4))
    else:
        body = body.replace("@@TANGENTIAL@@", "pass")
        body = body.replace("@@TANGENTIAL_ENERGY_OLD@@", "pass")
    if law.cohesive:
        C = law.cohesion
        ren = cohesion_renames or {}
        old = coh_old_t.replace(
            "@@COH_CONTACT_ENERGY_OLD@@", sc(C.formula("contact_energy"), h="h_o")
        ).replace("@@COH_DISTANT_ENERGY_OLD@@", sc(C.formula("distant_energy"), g="g_o"))
        coh = coh_t
        for key, formula in (
            ("COH_CONTACT_FORCE", "contact_force"),
            ("COH_DISTANT_FORCE", "distant_force"),
            ("COH_CONTACT_ENERGY", "contact_energy"),
            ("COH_DISTANT_ENERGY", "distant_energy"),
        ):
            coh = coh.replace(f"@@{key}@@", sc(C.formula(formula), **ren.get(formula, {})))
        body = body.replace("@@COHESION_ENERGY_OLD@@", indent(old, spaces))
        body = body.replace("@@COHESION@@", indent(coh, spaces))
    else:
        body = body.replace("@@COHESION_ENERGY_OLD@@", "pass")
        body = body.replace("@@COHESION@@", "pass")
    return body


def normal_slots(law: ContactLaw, sc: Callable[..., str], ms: str) -> dict:
    """The normal and damping formulas at hc (h where touching, 0 where apart) and at the
    last step's h_o, with the reduced mass written ``ms``."""
    N = law.normal
    return {
        "NORMAL_FORCE": sc(N.formula("force"), h="hc"),
        "NORMAL_STIFFNESS": sc(N.formula("stiffness"), h="hc"),
        "NORMAL_ENERGY": sc(N.formula("energy"), h="hc"),
        "NORMAL_ENERGY_OLD": sc(N.formula("energy"), h="h_o"),
        "DAMPING_FORCE": sc(law.damping.formula("force"), ms=ms, gdt="dt"),
    }
