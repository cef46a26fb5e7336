"""Internal state measures of a packing, shared by protocols and probes.

Pure NumPy functions on contact arrays. References: [Roux-review] (docs/REFERENCES.md) (Eqs. 6,
12-20, 34) and [Roux-lectures-2] (rattlers, backbone, z*, displacement fluctuation Delta^2).

Conventions (SI throughout, as in :mod:`openmm_gran.state.state` and
:mod:`openmm_gran.contact.numpy_law`):

* a contact is a pair i < j with ``image``; the branch vector is
  ``r_ij = x_j + image @ cell - x_i`` (m), the unit normal ``n = r_ij/|r_ij|`` points from i
  to j, the overlap is ``h = R_i + R_j - |r_ij|`` (m) and a pair is a contact when h > 0;
* contacts come from the one builder :func:`openmm_gran.analysis.network.contacts_of_state`:
  ``normal_force`` is the elastic normal force of the contact law (N, the viscous part, which
  vanishes in equilibrium, left out; plus the capillary attraction where bridges act);
  ``tangential_force`` (N, (Nc, 3)) is the tangential force exerted by i on j, taken from
  ``state.contacts`` where the pair (i, j, image) is listed there, zero otherwise;
* stresses are positive in compression (Pa), strains are positive in compression (relative
  length reductions);
* orientation statistics refer to one axis (``axis`` = 0, 1, 2 for x, y, z; default 2, the
  axis of oedometric and triaxial compression in :mod:`protocols`), called "1" in [Roux-review].

Rattlers ([Roux-lectures-2], [Roux-review]): grains that carry no force. They are found by iterative
removal: a grain with fewer than ``k`` contacts with the remaining grains cannot be in equilibrium
under non-zero contact forces, so it is removed with its contacts, and the removal is repeated until
no such grain remains. k = 2 for frictional grains (one contact force cannot be balanced; two
opposite ones can, inside the Coulomb cones) and k = d + 1 for frictionless ones (central
forces need at least d + 1 contacts in generic positions): 4 for spheres, 3 for disks. The
remaining grains and contacts form the backbone (the force-carrying network).

2D states (disks, ``state.dimension == 2``): Phi = sum pi R^2 / A, the network's arrays
keep 3 components with z = 0, stresses are in N/m, and `summary` uses the 2D forms
(pressure = trace/2, Eq. 6 as P = z Phi <F_N>/(pi a)).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from openmm_gran.analysis import network as _network
from openmm_gran.contact.law import SLIDING_TOL, at_coulomb_limit
from openmm_gran.contact.numpy_law import contact_stress

__all__ = [
    "ContactNetwork",
    "contact_network",
    "solid_fraction",
    "void_ratio",
    "coordination",
    "contact_counts",
    "rattlers",
    "backbone",
    "coordination_measures",
    "z_star_star",
    "force_moment",
    "z_tilde",
    "friction_mobilization",
    "fabric_tensor",
    "orientation_coefficients",
    "force_anisotropy",
    "k0_estimate",
    "force_distribution",
    "network_stress",
    "displacement_fluctuation",
    "summary",
]


# --------------------------------------------------------------------------- network
#: the contacts of a state: the project's one contact-network type (openmm_gran.analysis.network)
ContactNetwork = _network.ContactNetwork

if TYPE_CHECKING:  # the annotations only (no import at run time)
    from openmm_gran.state.state import ContactModel, Materials, State


def contact_network(state: State) -> ContactNetwork:
    """All touching pairs (h > 0) of ``state`` with their geometry and forces
    (:func:`openmm_gran.analysis.network.contacts_of_state`: elastic normal forces of the contact
    law plus bridges, tangential forces matched on (i, j, image) against
    ``state.contacts``; listed pairs that no longer touch are ignored)."""
    return _network.contacts_of_state(state)


# ------------------------------------------------------------------- density, coordination
def solid_fraction(state: State) -> float:
    """Phi = sum (4/3) pi R^3 / V (-), sum pi R^2 / A for disks."""
    return float(state.solid_fraction)


def void_ratio(phi: float) -> float:
    """Void ratio e = (1 - Phi)/Phi (-) of the solid fraction ``phi`` (-) (Eq. 21 of
    [Roux-review])."""
    return (1.0 - phi) / phi


def contact_counts(pairs: np.ndarray, n_grains: int) -> np.ndarray:
    """Number of contacts of each grain (int (N,))."""
    pairs = np.asarray(pairs, np.int64).reshape(-1, 2)
    return np.bincount(pairs.ravel(), minlength=n_grains)


def coordination(pairs: np.ndarray, n_grains: int) -> float:
    """z = 2 Nc / N over all listed contacts (-)."""
    return 2.0 * len(pairs) / n_grains


def rattlers(
    pairs: np.ndarray,
    n_grains: int,
    frictionless: bool,
    min_contacts: int | None = None,
    dimension: int = 3,
) -> np.ndarray:
    """Bool (N,) mask of the rattlers, by iterative removal (module doc).

    A grain is removed while it has fewer than ``min_contacts`` contacts with non-removed
    grains; default d + 1 (4 for spheres, 3 for disks: ``dimension``) if ``frictionless``,
    else 2. Grains with no contact are rattlers.
    """
    if dimension not in (2, 3):
        raise ValueError(f"dimension must be 2 or 3, got {dimension!r}")
    k = ((dimension + 1) if frictionless else 2) if min_contacts is None else int(min_contacts)
    pairs = np.asarray(pairs, np.int64).reshape(-1, 2)
    removed = np.zeros(n_grains, bool)
    active = np.ones(len(pairs), bool)
    while True:
        counts = np.bincount(pairs[active].ravel(), minlength=n_grains)
        new = (~removed) & (counts < k)
        if not new.any():
            return removed
        removed |= new
        active &= ~(removed[pairs[:, 0]] | removed[pairs[:, 1]])


def backbone(
    pairs: np.ndarray,
    n_grains: int,
    frictionless: bool,
    min_contacts: int | None = None,
    dimension: int = 3,
) -> tuple[np.ndarray, np.ndarray]:
    """(rattler mask (N,), backbone contact mask (Nc,)): contacts between non-rattlers."""
    rat = rattlers(pairs, n_grains, frictionless, min_contacts, dimension)
    pairs = np.asarray(pairs, np.int64).reshape(-1, 2)
    keep = ~(rat[pairs[:, 0]] | rat[pairs[:, 1]]) if len(pairs) else np.zeros(0, bool)
    return rat, keep


def free_spin_energy(
    net: ContactNetwork,
    radius: np.ndarray,
    v: np.ndarray,
    w: np.ndarray,
    mass: np.ndarray,
    inertia: np.ndarray,
    keep: np.ndarray | None = None,
) -> np.ndarray:
    """Kinetic energy (J, per grain (N,)) in the free spin of the grains with exactly two
    contacts: the rigid rotation about the line through their two contact points.

    That motion leaves both contact points at rest, so the contacts neither resist nor damp
    it (no rolling or twisting resistance): its energy can stay in the packing forever
    without any force changing, the case of a few grains of a loose frictional packing.
    The mode of grain k, with contact points p1, p2 relative to its centre (lever arms
    R - h/2 along the normals) and e = (p2 - p1)/|p2 - p1|, is (v_m, w_m) = (-e x p1, e);
    its energy is the mass-metric projection (m v.v_m + I w.e)^2 / (2 (m |v_m|^2 + I)).
    ``keep`` (bool (Nc,)) selects the contacts counted (default all, e.g. the backbone);
    v, w (N, 3) are velocities relative to the affine flow (m/s) and angular velocities
    (rad/s). Zero for grains with another number of contacts, and in 2D (the mode is then
    out of the plane, where disks have no velocity).
    """
    n = len(radius)
    out = np.zeros(n)
    keep = np.ones(len(net.pairs), bool) if keep is None else np.asarray(keep, bool)
    pairs = net.pairs[keep]
    if len(pairs) == 0:
        return out
    nrm = net.normal[keep]
    h = net.overlap[keep]
    ri, rj = radius[pairs[:, 0]], radius[pairs[:, 1]]
    # contact points relative to each grain's centre: +l_i n on i, -l_j n on j
    grain = np.concatenate([pairs[:, 0], pairs[:, 1]])
    point = np.concatenate([(ri - h / 2)[:, None] * nrm, -(rj - h / 2)[:, None] * nrm])
    two = np.bincount(grain, minlength=n) == 2
    sel = two[grain]
    if not sel.any():
        return out
    g, pt = grain[sel], point[sel]
    order = np.argsort(g, kind="stable")
    g, pt = g[order], pt[order]
    k = g[0::2]
    p1, p2 = pt[0::2], pt[1::2]
    e = p2 - p1
    e /= np.linalg.norm(e, axis=1)[:, None]
    vm = -np.cross(e, p1)
    m, inn = mass[k], inertia[k]
    norm2 = m * np.einsum("ij,ij->i", vm, vm) + inn
    proj = m * np.einsum("ij,ij->i", v[k], vm) + inn * np.einsum("ij,ij->i", w[k], e)
    out[k] = 0.5 * proj**2 / norm2
    return out


def stiffness_number(
    contact_model: ContactModel,
    materials: Materials,
    pressure: float,
    mean_diameter: float,
    dimension: int = 3,
) -> float:
    """Stiffness number kappa (-) at pressure P (Pa; N/m in 2D): (E~/P)^(2/3) with
    E~ = E/(1 - nu^2) of material 0 for the Hertz law (Eq. 7 of [Roux-review]),
    K_N/(a^(d-2) P) for the linear law (K_N/P in 2D, [Roux-lectures-1]; a the mean diameter).
    inf at P <= 0."""
    if not pressure > 0:
        return float("inf")
    from openmm_gran.contact.normal import NORMAL

    return NORMAL[contact_model.normal]().stiffness_number(
        contact_model, materials, pressure, mean_diameter, dimension
    )


def z_star_star(z_star: float, x2: float, x0: float) -> float:
    """z** = z* + 2 x2 / (3 (1 - x0)) (Eq. 34 of [Roux-review]), x2 and x0 fractions of all N
    grains."""
    return z_star + 2.0 * x2 / (3.0 * (1.0 - x0))


def coordination_measures(
    pairs: np.ndarray,
    n_grains: int,
    frictionless: bool,
    min_contacts: int | None = None,
    dimension: int = 3,
) -> dict:
    """z, x0, z*, x2, z** of a contact list.

    z = 2 Nc / N over all contacts; x0 = rattler fraction; z* = 2 Nc_b / N_b over the
    backbone (equal to z/(1 - x0) when rattlers have no contact at all); x2 = (backbone
    grains with exactly 2 backbone contacts) / N; z** of Eq. 34 (meaningful with friction:
    [Roux-review] Eq. 35, H = (3/2) N (1 - x0)(z** - 4)). z* and z** are NaN without a backbone.
    ``dimension`` selects the frictionless rattler rule (d + 1 contacts).
    """
    rat, keep = backbone(pairs, n_grains, frictionless, min_contacts, dimension)
    nb = int(n_grains - rat.sum())
    ncb = int(keep.sum())
    counts_b = contact_counts(np.asarray(pairs).reshape(-1, 2)[keep], n_grains)
    x0 = float(rat.mean())
    x2 = float(np.sum((~rat) & (counts_b == 2)) / n_grains)
    zs = 2.0 * ncb / nb if nb else float("nan")
    return {
        "z": coordination(pairs, n_grains),
        "x0": x0,
        "z_star": zs,
        "x2": x2,
        "z_star_star": z_star_star(zs, x2, x0) if nb else float("nan"),
        "n_rattlers": int(rat.sum()),
        "n_backbone_contacts": ncb,
    }


# ------------------------------------------------------------------------ force statistics
def force_moment(fn: np.ndarray, alpha: float) -> float:
    """Reduced moment Z(alpha) = <F_N^alpha> / <F_N>^alpha (Eq. 12 of [Roux-review]), forces
    >= 0."""
    fn = np.asarray(fn, float)
    m = fn.mean()
    return float(np.mean(fn**alpha) / m**alpha)


def z_tilde(
    fn: np.ndarray, ft: np.ndarray, alpha_t: float | np.ndarray, exponent: float = 5.0 / 3.0
) -> float:
    """Z~(5/3) = <F_N^{5/3} (1 + r_TN^2/alpha_T)> / <F_N>^{5/3} (Eq. 13 of [Roux-review]).

    fn (Nc,) N; ft tangential forces (Nc, 3) or magnitudes (Nc,) N; r_TN = |F_T|/F_N;
    alpha_t = K_T/K_N, scalar or (Nc,) (2(1-nu)/(2-nu) for one material).
    """
    fn = np.asarray(fn, float)
    ft = np.asarray(ft, float)
    ftm = np.linalg.norm(ft, axis=-1) if ft.ndim == 2 else np.abs(ft)
    r = np.divide(ftm, fn, out=np.zeros_like(fn), where=fn > 0)
    return float(
        np.mean(fn**exponent * (1.0 + r**2 / np.asarray(alpha_t, float))) / fn.mean() ** exponent
    )


def friction_mobilization(
    fn: np.ndarray, ft: np.ndarray, mu: float, tol: float = SLIDING_TOL
) -> tuple[float, float]:
    """(fraction of contacts with |F_T| >= (1 - tol) mu F_N, mean of |F_T| / (mu F_N)),
    tol the contact law's sliding tolerance (openmm_gran.contact.law.SLIDING_TOL).

    Both are NaN for mu = 0 (frictionless: mobilization undefined) or without contacts.
    """
    fn = np.asarray(fn, float)
    ft = np.asarray(ft, float)
    if mu <= 0 or len(fn) == 0:
        return float("nan"), float("nan")
    ftm = np.linalg.norm(ft, axis=-1) if ft.ndim == 2 else np.abs(ft)
    cap = mu * fn
    ratio = np.divide(ftm, cap, out=np.zeros_like(fn), where=cap > 0)
    return float(np.mean(at_coulomb_limit(fn, ftm, mu, tol))), float(ratio.mean())


def force_distribution(
    fn: np.ndarray, bins: int = 50, range: tuple[float, float] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Histogram of f = F_N/<F_N> (-) of the normal forces ``fn`` (N): (bin edges,
    probability density of f), integral 1."""
    fn = np.asarray(fn, float)
    f = fn / fn.mean()
    pdf, edges = np.histogram(f, bins=bins, range=range, density=True)
    return edges, pdf


# ------------------------------------------------------------------------- fabric, anisotropy
def fabric_tensor(normals: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """F_ab = <n_a n_b> (trace 1); with ``weights`` w, sum w n_a n_b / sum w."""
    n = np.asarray(normals, float)
    if weights is None:
        return np.einsum("ca,cb->ab", n, n) / len(n)
    w = np.asarray(weights, float)
    return np.einsum("c,ca,cb->ab", w, n, n) / w.sum()


def orientation_coefficients(normals: np.ndarray, axis: int = 2) -> dict:
    """Legendre coefficients of the density P(x) of x = |n_axis| on [0, 1] (Eq. 14 of
    [Roux-review]):

    P(x) = 1 + A2 (3x^2 - 1) + A4 (35x^4 - 30x^2 + 3), with
    c2 = <x^2> - 1/3 (Eq. 16), A2 = (15/4) c2 (Eq. 15), A4 = (9/64)(35<x^4> - 30<x^2> + 3)
    (Eq. 17). All vanish for an isotropic orientation distribution.
    """
    x = np.abs(np.asarray(normals, float)[:, axis])
    m2, m4 = np.mean(x**2), np.mean(x**4)
    c2 = m2 - 1.0 / 3.0
    return {
        "c2": float(c2),
        "A2": float(15.0 / 4.0 * c2),
        "A4": float(9.0 / 64.0 * (35.0 * m4 - 30.0 * m2 + 3.0)),
    }


def _q(k, x):
    """The even Legendre-type polynomials of Eq. 14: Q0 = 1, Q2 = 3x^2 - 1, Q4."""
    if k == 0:
        return np.ones_like(x)
    if k == 2:
        return 3.0 * x**2 - 1.0
    return 35.0 * x**4 - 30.0 * x**2 + 3.0


def force_anisotropy(normals: np.ndarray, fn: np.ndarray, axis: int = 2, order: int = 2) -> float:
    """f~2 of Eq. 19 of [Roux-review]: (1/4pi) int F(|n1|) n1^2 d^2n - 1/3 = int_0^1 F(x) x^2
    dx - 1/3.

    F(x) is the mean normal force of the contacts with |n_axis| = x divided by the global
    mean <F_N>, hence int_0^1 P(x) F(x) dx = 1 (Eq. 18) where P is the orientation density.
    The integral in Eq. 19 uses the *uniform* measure, not P: f~2 is the anisotropy of the
    forces alone, not the force-weighted fabric <F_N n1^2>/<F_N> - 1/3 (which is about
    c~2 + f~2). F is expanded as sum_{k<=order} c_k Q_k(x) (even Legendre terms, order 2 or
    4) and its coefficients are the solution of the moment equations
    int_0^1 P F Q_k dx = <F_N Q_k(x)>/<F_N>, with P truncated after A4 as in Eq. 14
    (the k = 0 equation is Eq. 18). Exact when P and F are of that form; f~2 = 0 whenever
    all forces are equal, whatever the fabric.
    """
    x = np.abs(np.asarray(normals, float)[:, axis])
    fn = np.asarray(fn, float)
    oc = orientation_coefficients(normals, axis)
    ks = [0, 2] if order == 2 else [0, 2, 4]
    xg, wg = np.polynomial.legendre.leggauss(12)  # exact for degree <= 23 on [-1, 1]
    xg, wg = 0.5 * (xg + 1.0), 0.5 * wg  # mapped to [0, 1]
    p = 1.0 + oc["A2"] * _q(2, xg) + oc["A4"] * _q(4, xg)
    m = np.array([[np.sum(wg * p * _q(k, xg) * _q(l, xg)) for l in ks] for k in ks])
    b = np.array([np.mean(fn * _q(k, x)) for k in ks]) / fn.mean()
    c = np.linalg.solve(m, b)
    integral = sum(ck * np.sum(wg * _q(k, xg) * xg**2) for ck, k in zip(c, ks))
    return float(integral - 1.0 / 3.0)


def k0_estimate(c2: float, f2: float) -> float:
    """Stress ratio K0 = sigma_2/sigma_1 estimated from c~2 and f~2 (Eq. 20 of [Roux-review]).

    Ignoring tangential forces and to first order in s = c~2 + f~2, sigma_11 is proportional
    to 1/3 + s and, the trace being fixed, sigma_22 = sigma_33 to 1/3 - s/2, whence
    K0 = (2 - 3 s)/(2 + 6 s). (The transcript of [Roux-review] at hand prints 2 + 3 s in the
    denominator, which is inconsistent with its own Eqs. 16 and 19 at first order:
    tests/test_measures.py checks this form against the stress ratio of a constructed
    network.)
    """
    s = c2 + f2
    return (2.0 - 3.0 * s) / (2.0 + 6.0 * s)


def network_stress(net: ContactNetwork) -> np.ndarray:
    """Contact stress (1/V) sum F_a r_b of Eq. 5 of [Roux-review] (Pa, compression positive)."""
    force = net.normal_force[:, None] * net.normal + net.tangential_force
    return contact_stress(force, net.branch, net.volume)


# ------------------------------------------------------------------ displacement fluctuation
def displacement_fluctuation(
    state_a: State,
    state_b: State,
    mask: np.ndarray | None = None,
    length: float | None = None,
    remove_translation: bool = True,
) -> float:
    """Delta^2 between two states of the same grains ([Roux-lectures-2]):

    Delta^2 = sum_{i in mask} |u~_i|^2 / (n* a^2 ||eps||^2), with u~_i = x_i^B - x_i^A T the
    non-affine displacement, T = cell_A^-1 cell_B the affine map of the cell (rows are cell
    vectors, x_B = x_A T for an affine motion), eps = I - sym(T) the strain (compression
    positive, as u~ = u + eps.r in [Roux-lectures-2]), ||eps|| its Frobenius norm, n* the number of
    grains in ``mask`` (default: the non-rattlers of state A, frictionless if A's contact model is),
    and a = ``length`` (default the mean grain diameter 2<R> of those grains), so Delta^2 is
    dimensionless. u~ is taken to the nearest periodic image in cell B (positions may be
    wrapped differently in A and B; non-affine displacements must stay below half a cell).
    With ``remove_translation`` the mean of u~ over the mask is removed: in a periodic cell a
    global translation is not a deformation, and the origin of the affine map is arbitrary.
    Raises ValueError when the grain counts differ or eps = 0 (Delta^2 undefined).
    """
    if state_a.n != state_b.n:
        raise ValueError(
            f"displacement_fluctuation: the states have {state_a.n} and "
            f"{state_b.n} grains; they must describe the same grains"
        )
    ta = np.linalg.solve(state_a.cell, state_b.cell)  # cell_A^-1 cell_B
    eps = np.eye(len(ta)) - 0.5 * (ta + ta.T)
    enorm2 = float(np.sum(eps**2))
    if enorm2 == 0.0:
        raise ValueError(
            "displacement_fluctuation: the cells are equal (zero strain): "
            "Delta^2 is normalized by ||eps||^2 and is undefined"
        )
    if mask is None:
        net = contact_network(state_a)
        fr = _is_frictionless(state_a)
        mask = ~rattlers(net.pairs, state_a.n, fr, dimension=getattr(state_a, "dimension", 3))
    mask = np.asarray(mask, bool)
    if not mask.any():
        raise ValueError("displacement_fluctuation: no grain selected (empty mask)")
    u = state_b.position - state_a.position @ ta
    s = np.linalg.solve(state_b.cell.T, u.T).T  # fractional coordinates in cell B
    u = (s - np.rint(s)) @ state_b.cell
    u = u[mask]
    if remove_translation:
        u = u - u.mean(axis=0)
    a = 2.0 * float(np.mean(state_a.radius[mask])) if length is None else float(length)
    return float(np.sum(u**2) / (len(u) * a * a * enorm2))


# ------------------------------------------------------------------------------ summary
def _is_frictionless(state: State) -> bool:
    return bool(state.contact_model.law().frictionless)


def _force_measures(sub, net, dim: int, axis: int) -> dict:
    """The force and orientation measures of summary (NaN where the contacts do not give them)."""
    out = {}
    nan = float("nan")
    if sub.n_contacts and dim == 2:
        # the orientation expansions below (Legendre polynomials on the sphere) are 3D;
        # in 2D only the fabric c2 = <n_axis^2> - 1/2 is reported
        fn, ft = sub.normal_force, sub.tangential_force
        slide, mob = friction_mobilization(fn, ft, net.friction)
        out.update(
            {
                "mean_normal_force": float(fn.mean()),
                "Z_1_3": force_moment(fn, 1 / 3),
                "Z_2": force_moment(fn, 2.0),
                "Z_tilde_5_3": z_tilde(fn, ft, sub.alpha_t),
                "sliding_fraction": slide,
                "mobilization": mob,
                "c2": float(np.mean(sub.normal[:, axis] ** 2) - 0.5),
                "A2": nan,
                "A4": nan,
                "f2": nan,
                "k0_estimate": nan,
            }
        )
    elif sub.n_contacts:
        fn, ft = sub.normal_force, sub.tangential_force
        oc = orientation_coefficients(sub.normal, axis)
        f2 = force_anisotropy(sub.normal, fn, axis)
        slide, mob = friction_mobilization(fn, ft, net.friction)
        out.update(
            {
                "mean_normal_force": float(fn.mean()),
                "Z_1_3": force_moment(fn, 1 / 3),
                "Z_2": force_moment(fn, 2.0),
                "Z_tilde_5_3": z_tilde(fn, ft, sub.alpha_t),
                "sliding_fraction": slide,
                "mobilization": mob,
                "c2": oc["c2"],
                "A2": oc["A2"],
                "A4": oc["A4"],
                "f2": f2,
                "k0_estimate": k0_estimate(oc["c2"], f2),
            }
        )
    else:
        for k in (
            "mean_normal_force",
            "Z_1_3",
            "Z_2",
            "Z_tilde_5_3",
            "sliding_fraction",
            "mobilization",
            "c2",
            "A2",
            "A4",
            "f2",
            "k0_estimate",
        ):
            out[k] = nan
    return out


def summary(
    state: State, axis: int = 2, frictionless: bool | None = None, backbone_only: bool = True
) -> dict:
    """All scalar measures of ``state`` as a flat dict of Python scalars (JSON-ready).

    ``frictionless`` selects the rattler criterion (default: from state.contact_model, mu = 0
    or tangential "none"). Force and orientation statistics use the backbone contacts
    (``backbone_only``) or all contacts. Keys: phi, e, z, x0, z_star, x2, z_star_star,
    n_contacts, n_rattlers, mean_normal_force (N), Z_1_3, Z_2, Z_tilde_5_3,
    sliding_fraction, mobilization, c2, A2, A4, f2, k0_estimate, pressure (Pa, from the
    contact forces), stress_ratio (mean of the two transverse contact stresses over the one
    along ``axis``), pressure_eq6 (z Phi <F_N>/(pi a^2), Eq. 6, with a = mean diameter).
    """
    fr = _is_frictionless(state) if frictionless is None else bool(frictionless)
    dim = int(getattr(state, "dimension", 3))
    if dim == 2 and axis == 2:
        axis = 1  # the compression axis of the 2D biaxial test ("2" of [Roux-review])
    net = contact_network(state)
    phi = solid_fraction(state)
    cm = coordination_measures(net.pairs, state.n, fr, dimension=dim)
    _, keep = backbone(net.pairs, state.n, fr, dimension=dim)
    sub = net.subset(keep) if backbone_only else net
    out = {
        "phi": phi,
        "e": void_ratio(phi),
        "frictionless_rattler_rule": fr,
        "axis": axis,
        "n_grains": state.n,
        "n_contacts": net.n_contacts,
    }
    out.update(cm)
    nan = float("nan")
    out.update(_force_measures(sub, net, dim, axis))
    sig = network_stress(net)[:dim, :dim]
    out["pressure"] = float(np.trace(sig) / dim)
    others = [k for k in range(dim) if k != axis]
    lateral = float(np.mean([sig[k, k] for k in others]))
    out["stress_ratio"] = lateral / float(sig[axis, axis]) if sig[axis, axis] != 0 else nan
    a = 2.0 * float(state.radius.mean())
    # Eq. 6: P = z Phi <F_N>/(pi a^2) (3D); its 2D form z Phi <F_N>/(pi a) (N/m)
    out["pressure_eq6"] = (
        out["z"] * phi * float(net.normal_force.mean()) / (np.pi * a ** (dim - 1))
        if net.n_contacts
        else 0.0
    )
    return out
