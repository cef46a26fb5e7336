"""The contact network of a state and its pinned degrees of freedom.

Contacts are the pairs with overlap h > 0 of :func:`openmm_gran.analysis.network.contacts_of_state`
(the project's one builder). For each contact c = (i, j) with i < j: branch vector
r = x_j + image*L - x_i, unit normal n = r/|r| (from i to j), normal force F_N (elastic, plus
the capillary attraction of bridges), K_N and K_T from the contact law
(:class:`openmm_gran.contact.ContactLaw`: K_T = 0 when it is frictionless, mu = 0 or tangential
"none"), tangential force F_T (force by i on j, tangential part) from the state's contact
history when the pair (i, j, image) is listed there, 0 otherwise, and the sliding status
from the law. With rolling or twisting resistance, the rolling displacement u_r and twist
angle theta are read from the same history (/contacts/rolling_displacement,
/contacts/twist_angle, matched on the same pairs), and the law decides which contacts sit at
their rolling or twisting cap (``rolling_capped``, ``twisting_capped``).

Rattlers ([Roux-lectures-1], [Roux-lectures-2], [Roux-review]: grains carrying no force; the
backbone is the force carrying network of the other grains) are removed iteratively by coordination:
a grain cannot carry force in equilibrium with fewer than 2 contacts when contacts are frictional
(two contacts can transmit a force along the line joining them, which is why 2-coordinated
grains enter z** of [Roux-review] Eq. 34), and fewer than d+1 = 4 contacts when they are
frictionless (central forces on a sphere must not all lie in a half-space). Removing a rattler can
make its neighbours rattlers, hence the iteration. Fixed grains are supports, never rattlers;
contacts between two fixed grains are left out of the backbone (they cannot deform).

The pinned network ([Roux-lectures-1], "Computation of elastic moduli in simulations"): rattler DOFs
removed, the free rotation of each 2-coordinated grain about the axis through its two
contact points pinned (with K(2) neglected it is a zero mode: the grain rolls about that axis;
we remove the rotation component along the axis, which kills that mechanism), the global
translation pinned (the 3 translations of one backbone grain), rotations pinned altogether for
frictionless contacts (they do not enter the relative displacements), fixed grains pinned.

DOF layout (:class:`DofLayout`): U = (u~_0..u~_{N-1} [3N], theta_0..theta_{N-1} [3N, only with
rotations], gamma [6, only with strain]), gamma = (e11, e22, e33, 2e23, 2e13, 2e12) the
engineering Voigt strain, compression positive (u_i = -eps r_i + u~_i, [Roux-lectures-1]).

Two dimensions (disks, ``dimension = 2``): the network keeps (Nc, 3) arrays with every z
component 0 (disks in the plane z = 0) and its ``volume`` is the cell area (m^2), so that
stresses are forces per unit length (N/m) and K_N, K_T are in N/m. Each disk has 3 DOFs,
U = (u~_x, u~_y [2N], theta_z [N, frictional only], gamma [3]) with
gamma = (e11, e22, 2e12) (the same engineering Voigt convention restricted to the plane,
order (11, 22, 12)). Rattlers: fewer than 2 contacts (frictional) or fewer than d+1 = 3
(frictionless: central forces on a disk must not all lie in a half-plane). Pinning: the 2
translations of one backbone disk, all rotations for frictionless contacts; a 2-coordinated
disk has no free rotation to pin (its only rotation, about z, moves both contact points
tangentially: u.t + R theta = 0 and -u.t + R theta = 0 at two contacts force theta = 0),
so the 3D two-contact pinning does not apply.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp

from openmm_gran.analysis.network import ContactNetwork
from openmm_gran.state.state import State

if TYPE_CHECKING:  # the annotations only
    from openmm_gran.contact.law import ContactLaw

#: engineering Voigt pairs (a, b) of the strain/stress components, per dimension:
#: gamma_I = (2 - delta_ab) e_ab, sigma_I = sigma_ab, in this order.
VOIGT = {3: ((0, 0), (1, 1), (2, 2), (1, 2), (0, 2), (0, 1)), 2: ((0, 0), (1, 1), (0, 1))}
#: rotation axes of a grain (components of theta that are DOFs), per dimension
ROTATION_AXES = {3: (0, 1, 2), 2: (2,)}


def check_dimension(d: int) -> int:
    """The dimension as an int (2 or 3), or a ValueError naming it."""
    if d not in (2, 3):
        raise ValueError(f"dimension must be 2 (disks) or 3 (spheres), got {d!r}")
    return int(d)


def rattler_min_contacts(dimension: int, frictional: bool) -> int:
    """Fewest contacts of a non-rattler: 2 with friction, d + 1 without (module doc)."""
    return 2 if frictional else check_dimension(dimension) + 1


@dataclass
class ProbeNetwork:
    """The contact network as the probes see it: a view of the project's one contact type
    (:class:`openmm_gran.analysis.network.ContactNetwork`, ``contacts``, not a copy of it) with the
    grain data and the backbone: the rattlers (N,) and the ``active`` contacts (Nc,) that
    the pinning (:func:`pin`) keeps.

    ``i``, ``j``, ``image``, ``branch``, ``normal``, ``overlap``, ``kn``, ``fn`` (net normal
    force), ``fcoh`` (its capillary part) and, when ``frictional``, ``kt`` and ``ft`` (the
    tangential force by i on j) are the arrays of ``contacts``; a network probed without
    friction (``frictional`` False) reads K_T = 0 and F_T = 0.

    ``dimension`` 3 (spheres) or 2 (disks in the plane z = 0: every z component of the
    (Nc, 3) and (N, 3) arrays is 0, ``volume`` is the area L_x L_y in m^2; module doc)."""

    contacts: ContactNetwork  # the one contact type (openmm_gran.analysis.network)
    radius: np.ndarray  # (N,)
    lengths: np.ndarray  # (3,)
    fixed: np.ndarray  # (N,) bool
    frictional: bool = True  # tangential stiffness and rotations enter
    solid_fraction: float = float("nan")
    young_modulus: float = float("nan")
    poisson_ratio: float = float("nan")
    density: float = float("nan")
    rattler: np.ndarray = field(default=None)  # (N,) bool
    active: np.ndarray = field(default=None)  # (Nc,) bool: contact of the backbone
    position: np.ndarray = field(default=None)  # (N, 3) grain centres (wrapped as stored)
    mass: np.ndarray = field(default=None)  # (N,) kg
    law: object = field(default=None)  # the ContactLaw (openmm_gran.contact)
    dimension: int = 3  # 3 spheres, 2 disks (module doc)

    def __post_init__(self):
        self.dimension = check_dimension(self.dimension)
        self._no_tangential = None
        if self.dimension == 2:
            for name in ("branch", "normal", "ft", "position"):
                a = getattr(self, name)
                if a is not None and len(a) and np.any(np.asarray(a)[:, 2] != 0):
                    raise ValueError(
                        f"2D network: {name} has non-zero z components "
                        "(disks lie in the plane z = 0)"
                    )

    # ------------------------------------------------ the contacts' arrays (views)
    i = property(lambda self: self.contacts.pairs[:, 0])
    j = property(lambda self: self.contacts.pairs[:, 1])
    image = property(lambda self: self.contacts.image)
    branch = property(lambda self: self.contacts.branch)
    normal = property(lambda self: self.contacts.normal)
    overlap = property(lambda self: self.contacts.overlap)
    kn = property(lambda self: self.contacts.kn)
    fn = property(lambda self: self.contacts.normal_force)
    fcoh = property(lambda self: self.contacts.cohesion_force)
    friction = property(lambda self: float(self.contacts.friction))

    def _zeros(self, name):
        if self._no_tangential is None:
            nc = self.contacts.n_contacts
            self._no_tangential = {"kt": np.zeros(nc), "ft": np.zeros((nc, 3))}
        return self._no_tangential[name]

    @property
    def kt(self) -> np.ndarray:
        return self.contacts.kt if self.frictional else self._zeros("kt")

    @property
    def ft(self) -> np.ndarray:
        return self.contacts.tangential_force if self.frictional else self._zeros("ft")

    @property
    def sliding(self) -> np.ndarray:
        """(Nc,) bool: contacts at the Coulomb limit, decided by the contact law from the
        current forces (repulsive part fn - fcoh, and ft)."""
        if self.law is None or not self.frictional:
            return np.zeros(self.nc, bool)
        fc = np.zeros(self.nc) if self.fcoh is None else self.fcoh
        return self.law.sliding(self.fn - fc, self.ft)

    # -------------------------------------- rolling and twisting history and caps
    rolling_displacement = property(lambda self: self.contacts.rolling_displacement)
    twist_angle = property(lambda self: self.contacts.twist_angle)

    @property
    def rstar(self) -> np.ndarray:
        """R* = R_i R_j/(R_i + R_j) per contact (m)."""
        ri, rj = self.radius[self.i], self.radius[self.j]
        return ri * rj / (ri + rj)

    @property
    def critical_force(self) -> np.ndarray:
        """LAMMPS' Fncrit of the rolling and twisting caps per contact (N): the repulsive
        normal force plus the bridge's pull-off force, (fn - fcoh) - fcoh
        (:meth:`openmm_gran.contact.ContactLaw.critical_force`)."""
        fc = np.zeros(self.nc) if self.fcoh is None else self.fcoh
        return self.contacts.repulsive_force - fc

    def _rolls(self, which: str) -> bool:
        """The law has that resistance (rolling or twisting) and rotations are DOFs."""
        law = self.law
        return bool(law is not None and self.frictional and getattr(law, which).active)

    @property
    def rolling_moment(self) -> np.ndarray:
        """The moment of the rolling spring by i on j (N m, (Nc, 3), in the contact plane):
        -k_roll R* n x u_r from the history u_r (at rest, no dashpot), = +K_R (theta_i -
        theta_j) projected on the plane in the elastic range (K_R = k_roll R*^2, the
        rolling rows of :func:`probes.rigidity.rotation_rows`); zero without rolling."""
        if not self._rolls("rolling"):
            return np.zeros((self.nc, 3))
        kr = float(self.law.model.rolling_stiffness)
        return -kr * self.rstar[:, None] * np.cross(self.normal, self.rolling_displacement)

    def twisting_constants(self) -> tuple:
        """(k_t N m/rad, gamma_t, mu_t m, d mu_t/dh) per contact of the twisting
        sub-model (:func:`openmm_gran.contact.twisting.twisting_constants`; K_T/K_N 0 when
        probed frictionless)."""
        from openmm_gran.contact.twisting import twisting_constants

        at = np.asarray(self.contacts.alpha_t, float) if self.frictional else np.zeros(self.nc)
        return twisting_constants(self.law, self.overlap, self.rstar, at, self.kn)

    @property
    def twisting_moment(self) -> np.ndarray:
        """The twisting moment by i on j along n (N m, (Nc,)): -k_t theta from the twist
        angle theta (at rest), = +k_t (theta_i - theta_j).n in the elastic range; zero
        without twisting (or in 2D)."""
        if not self._rolls("twisting") or self.dimension != 3:
            return np.zeros(self.nc)
        return -self.twisting_constants()[0] * self.twist_angle

    @property
    def rolling_capped(self) -> np.ndarray:
        """(Nc,) bool: contacts at the rolling cap |M_roll| = mu_roll R* F_crit, decided by
        the contact law (:meth:`openmm_gran.contact.ContactLaw.rolling_capped`) from the
        history, as :attr:`sliding` is from F_T."""
        if not self._rolls("rolling"):
            return np.zeros(self.nc, bool)
        kr = float(self.law.model.rolling_stiffness)
        fr = kr * np.linalg.norm(self.rolling_displacement, axis=1)
        return self.law.rolling_capped(self.critical_force, fr, self.rstar)

    @property
    def twisting_capped(self) -> np.ndarray:
        """(Nc,) bool: contacts at the twisting cap |M_t| = mu_t F_crit (sds: mu_twist;
        marshall: (2/3) mu a), decided by the contact law
        (:meth:`openmm_gran.contact.ContactLaw.twisting_capped`)."""
        if not self._rolls("twisting") or self.dimension != 3:
            return np.zeros(self.nc, bool)
        mu_t = self.twisting_constants()[2]
        return self.law.twisting_capped(self.critical_force, self.twisting_moment, mu_t)

    @property
    def n(self) -> int:
        return len(self.radius)

    @property
    def nc(self) -> int:
        return len(self.i)

    @property
    def volume(self) -> float:
        """Cell volume (m^3), or area (m^2) in 2D."""
        return float(np.prod(self.lengths[: self.dimension]))

    @property
    def force(self) -> np.ndarray:
        """Contact forces f_ij = F_N n + F_T (by i on j), (Nc, 3)."""
        return self.fn[:, None] * self.normal + self.ft

    def stress(self) -> np.ndarray:
        """Contact stress (1/V) sum_c f_c r_c (Pa, compression positive, [Roux-review] Eq. 5),
        3x3; in 2D (1/A) sum_c f_c r_c in N/m, z row and column 0."""
        return np.einsum("ca,cb->ab", self.force, self.branch) / self.volume

    def pressure(self) -> float:
        """tr(sigma)/d (Pa; N/m in 2D)."""
        return float(np.trace(self.stress()) / self.dimension)

    def coordination_counts(self, active: np.ndarray | None = None) -> np.ndarray:
        a = np.ones(self.nc, bool) if active is None else active
        return np.bincount(self.i[a], minlength=self.n) + np.bincount(self.j[a], minlength=self.n)

    def backbone(self) -> ProbeNetwork:
        """The same network restricted to backbone contacts (grains keep their indices)."""
        a = self.active
        return dataclasses.replace(
            self,
            contacts=self.contacts.subset(a),
            rattler=self.rattler.copy(),
            active=np.ones(int(a.sum()), bool),
        )

    def summary(self) -> dict:
        """z, z*, x0, x2 and counts (definitions of [Roux-lectures-2], [Roux-review])."""
        n = self.n
        x0 = float(self.rattler.mean()) if n else 0.0
        nb = int((~self.rattler).sum())
        ncb = int(self.active.sum())
        counts = self.coordination_counts(self.active)
        x2 = float(np.sum((counts == 2) & ~self.rattler) / n) if n else 0.0
        z = 2.0 * self.nc / n
        zs = 2.0 * ncb / nb if nb else 0.0
        out = dict(
            n_grains=n,
            n_contacts=self.nc,
            n_backbone_grains=nb,
            n_backbone_contacts=ncb,
            coordination=z,
            backbone_coordination=zs,
            rattler_fraction=x0,
            two_coordinated_fraction=x2,
        )
        if self.frictional and self.dimension == 3:
            out["corrected_coordination_zss"] = zs + 2 * x2 / (3 * (1 - x0)) if nb else 0.0
        return out


def tangential_name(net: ProbeNetwork) -> str:
    """Name of the tangential model in the stiffness ("none" when frictionless)."""
    if not net.frictional:
        return "none"
    t = getattr(net.law, "tangential", None)
    return getattr(t, "name", "unknown") if t is not None else "given"


def contact_network(
    state: State, tangential: str | None = None, rattler_rule: str | None = None
) -> ProbeNetwork:
    """Build the contact network of ``state`` and flag its rattlers.

    The contacts, K_N, K_T, forces and the frictionless/sliding status come from the one
    builder :func:`openmm_gran.analysis.network.contacts_of_state` and the state's contact law
    (:class:`openmm_gran.contact.ContactLaw`). A state whose friction is 0 is frictionless
    whatever its tangential model says. The dimension (3, or 2 for disks) is the state's.
    tangential: "mindlin" | "linear" | "none" overrides the state's tangential model; with
    "none" (or mu = 0) the network is frictionless (K_T = 0, no rotations, F_T ignored).
    rattler_rule: "frictional" (< 2 contacts) | "frictionless" (< d + 1 contacts); default
    follows the law.
    """
    from openmm_gran.analysis.network import contacts_of_state
    from openmm_gran.state.state import TANGENTIAL_MODELS

    model = state.contact_model
    if tangential is not None:
        if tangential not in TANGENTIAL_MODELS:
            raise ValueError(f"tangential must be one of {TANGENTIAL_MODELS}, got {tangential!r}")
        model = dataclasses.replace(model, tangential=tangential)
    law = model.law()
    c = contacts_of_state(state, law)
    dim = int(getattr(state, "dimension", getattr(c, "dimension", 3)))
    c.dimension = dim
    m0 = int(state.material[0]) if state.n else 0

    def material(name):
        """property of the first grain's material (nan where the materials have none)"""
        v = getattr(state.materials, name, None)
        return float(np.asarray(v)[m0]) if v is not None and np.size(v) > m0 else float("nan")

    return from_contacts(
        c,
        state.radius,
        state.lengths,
        position=state.position,
        mass=state.mass,
        fixed=state.fixed,
        law=law,
        solid_fraction=state.solid_fraction,
        young_modulus=material("young_modulus"),
        poisson_ratio=material("poisson_ratio"),
        density=material("density"),
        rattler_rule=rattler_rule,
    )


def _pad3(a, name, rows):
    """(rows, 3) float copy of a (rows, 2) or (rows, 3) array (2D data may come without z)."""
    a = np.asarray(a, float)
    if a.ndim != 2 or a.shape[0] != rows or a.shape[1] not in (2, 3):
        raise ValueError(f"{name}: expected shape ({rows}, 2) or ({rows}, 3), got {a.shape}")
    return np.concatenate([a, np.zeros((rows, 1))], axis=1) if a.shape[1] == 2 else a.copy()


def _in_3d(contacts: ContactNetwork) -> ContactNetwork:
    """``contacts`` itself, or (when it was given (Nc, 2) vectors of disks) a copy with
    their zero z components added."""
    nc = contacts.n_contacts
    vectors = ("image", "branch", "normal", "tangential_force")
    if all(np.shape(getattr(contacts, k)) == (nc, 3) for k in vectors):
        return contacts
    padded = {k: _pad3(getattr(contacts, k), k, nc) for k in vectors}
    padded["image"] = padded["image"].astype(np.int64)
    return dataclasses.replace(contacts, **padded)


def from_contacts(
    contacts: ContactNetwork,
    radius: np.ndarray,
    lengths: np.ndarray,
    position: np.ndarray | None = None,
    mass: np.ndarray | None = None,
    fixed: np.ndarray | None = None,
    law: ContactLaw | None = None,
    solid_fraction: float = float("nan"),
    young_modulus: float = float("nan"),
    poisson_ratio: float = float("nan"),
    density: float = float("nan"),
    rattler_rule: str | None = None,
    frictional: bool | None = None,
) -> ProbeNetwork:
    """The probes' network of an :class:`openmm_gran.analysis.network.ContactNetwork` (the project's
    one contact type, with its ``dimension``) plus the grain data, rattlers flagged.

    radius (N,) m; lengths (3,) or, in 2D, (2,) cell lengths (m; a 2D network's volume is
    L_x L_y, checked against ``contacts.volume``, its third length only a drawing thickness,
    2 R_max when not given); position (N, d) m; mass (N,) kg (in 2D a
    mass per unit thickness); fixed (N,) bool. ``frictional`` defaults to
    ``not contacts.frictionless``; ``rattler_rule`` as for :func:`contact_network`.
    """
    dim = check_dimension(int(getattr(contacts, "dimension", 3)))
    radius = np.asarray(radius, float).copy()
    n = len(radius)
    if contacts.n_grains != n:
        raise ValueError(f"contacts are of {contacts.n_grains} grains, radius has {n}")
    L = np.asarray(lengths, float).ravel()
    if len(L) == 2 and dim == 2:
        # a drawing thickness (rerun), no part of any volume: one largest diameter, as the
        # engine draws 2D runs (openmm_gran.files.recording.drawing_geometry)
        L = np.concatenate([L, [2.0 * float(radius.max()) if n else 1.0]])
    if len(L) != 3:
        raise ValueError(f"lengths: expected 3 cell lengths (2 in 2D), got {len(L)}")
    if dim == 2 and not np.isclose(float(np.prod(L[:2])), float(contacts.volume), rtol=1e-9):
        raise ValueError(
            f"2D network: contacts.volume = {contacts.volume} is not the cell "
            f"area L_x L_y = {np.prod(L[:2])}"
        )
    frictional = (not contacts.frictionless) if frictional is None else bool(frictional)
    net = ProbeNetwork(
        _in_3d(contacts),
        radius,
        L,
        np.zeros(n, bool) if fixed is None else np.asarray(fixed, bool).copy(),
        frictional,
        float(solid_fraction),
        young_modulus,
        poisson_ratio,
        density,
        position=None if position is None else _pad3(position, "position", n),
        mass=None if mass is None else np.asarray(mass, float).copy(),
        law=law,
        dimension=dim,
    )
    if rattler_rule not in (None, "frictional", "frictionless"):
        raise ValueError(
            f"rattler_rule must be 'frictional' or 'frictionless', got {rattler_rule!r}"
        )
    rule = rattler_rule or ("frictional" if frictional else "frictionless")
    remove_rattlers(net, rattler_min_contacts(dim, rule == "frictional"))
    return net


def remove_rattlers(net: ProbeNetwork, min_contacts: int) -> int:
    """Flag rattlers with :func:`openmm_gran.analysis.measures.rattlers` (iterative removal of
    grains with fewer than ``min_contacts`` contacts with the remaining grains) and deactivate their
    contacts. Fixed grains are supports, never rattlers: each gets ``min_contacts`` dummy
    self-pairs (i, i) (counted twice by the bincount of measures.rattlers, touching no other
    grain), so they are never removed; contacts between two fixed grains are left out (they
    never deform). Returns the number of rattlers."""
    from openmm_gran.analysis.measures import rattlers

    mobile = ~(net.fixed[net.i] & net.fixed[net.j])
    pairs = np.stack([net.i[mobile], net.j[mobile]], axis=1)
    fx = np.flatnonzero(net.fixed)
    if len(fx):
        dummy = np.repeat(fx, min_contacts)
        pairs = np.concatenate([pairs, np.stack([dummy, dummy], axis=1)])
    rattler = rattlers(pairs, net.n, frictionless=min_contacts > 2, min_contacts=min_contacts)
    rattler &= ~net.fixed
    active = mobile & ~(rattler[net.i] | rattler[net.j])
    net.rattler, net.active = rattler, active
    return int(rattler.sum())


@dataclass
class DofLayout:
    """Column layout of U: translations, rotations (optional), engineering strain (optional).

    Per grain ``dimension`` translations (3, or u_x, u_y in 2D) and, with ``rotations``,
    3 rotation components (theta_z only in 2D); then the engineering Voigt strains
    (6, or (e11, e22, 2e12) in 2D; :data:`VOIGT`)."""

    n: int
    rotations: bool = True
    strain: bool = True
    dimension: int = 3

    def __post_init__(self):
        self.dimension = check_dimension(self.dimension)

    @property
    def n_trans(self) -> int:
        """Translations per grain (d)."""
        return self.dimension

    @property
    def rotation_axes(self) -> tuple:
        """Components of theta that are DOFs (:data:`ROTATION_AXES`)."""
        return ROTATION_AXES[self.dimension]

    @property
    def n_rot(self) -> int:
        """Rotations per grain (3, or 1 in 2D)."""
        return len(self.rotation_axes)

    @property
    def voigt(self) -> tuple:
        """The (a, b) pairs of the strain DOFs, in order (:data:`VOIGT`)."""
        return VOIGT[self.dimension]

    @property
    def n_strain(self) -> int:
        return len(self.voigt)

    @property
    def rot0(self) -> int:
        return self.n_trans * self.n

    @property
    def strain0(self) -> int:
        return self.rot0 + (self.n_rot * self.n if self.rotations else 0)

    @property
    def size(self) -> int:
        return self.strain0 + (self.n_strain if self.strain else 0)

    def trans(self, g: np.ndarray | int) -> np.ndarray:
        """(..., d) columns of the translations of grains g."""
        return self.n_trans * np.asarray(g)[..., None] + np.arange(self.n_trans)

    def rot(self, g: np.ndarray | int) -> np.ndarray:
        """(..., n_rot) columns of the rotations of grains g."""
        return self.rot0 + self.n_rot * np.asarray(g)[..., None] + np.arange(self.n_rot)


def layout_of(net: ProbeNetwork, strain: bool = True) -> DofLayout:
    """The full DOF layout of a network (rotations when frictional, its dimension)."""
    return DofLayout(net.n, rotations=net.frictional, strain=strain, dimension=net.dimension)


@dataclass
class Pinning:
    """Free DOFs as the columns of a sparse basis P (layout.size x n_free): U = P U_free."""

    layout: DofLayout
    basis: sp.csr_matrix
    report: dict
    strain_cols: np.ndarray  # columns of P that are the 6 strain DOFs (empty if none)

    @property
    def n_free(self) -> int:
        return self.basis.shape[1]

    @property
    def free_cols(self) -> np.ndarray:
        """The columns of P that are free grain DOFs (all but the strain columns), in order."""
        mask = np.ones(self.n_free, bool)
        mask[self.strain_cols] = False
        return np.flatnonzero(mask)


def pin(
    net: ProbeNetwork,
    strain: bool = True,
    pin_translation: bool = True,
    pin_two_coordinated: bool = True,
) -> Pinning:
    """Pinned DOF basis of the backbone network (see the module docstring). In 2D there is
    no two-contact rotation to pin (module doc): ``pin_two_coordinated`` acts in 3D only."""
    rot = net.frictional
    lay = layout_of(net, strain)
    rows, cols, vals = [], [], []
    col = 0
    counts = net.coordination_counts(net.active)
    alive = ~net.rattler & ~net.fixed
    report = dict(
        rattlers=int(net.rattler.sum()),
        fixed_grains=int(net.fixed.sum()),
        rotations_pinned_frictionless=int(alive.sum()) if not rot else 0,
        two_coordinated_spins_pinned=0,
        translation_pinned_grain=None,
    )
    trans_pinned = -1
    if pin_translation and not net.fixed.any() and alive.any():
        cand = np.flatnonzero(alive)
        trans_pinned = int(cand[np.argmax(counts[cand])])
        report["translation_pinned_grain"] = trans_pinned
    free_t = np.flatnonzero(alive & (np.arange(net.n) != trans_pinned))

    def unit_columns(full_cols):
        """one basis column per listed full-layout column (grain-major order)"""
        nonlocal col
        full_cols = np.asarray(full_cols).ravel()
        rows.append(full_cols)
        cols.append(col + np.arange(len(full_cols)))
        vals.append(np.ones(len(full_cols)))
        col += len(full_cols)

    unit_columns(lay.trans(free_t))
    if rot:
        two = (
            np.flatnonzero(alive & (counts == 2))
            if pin_two_coordinated and net.dimension == 3
            else np.zeros(0, int)
        )
        full = np.flatnonzero(alive & ~np.isin(np.arange(net.n), two))
        unit_columns(lay.rot(full))
        if len(two):
            axes = _two_contact_axes(net, two)
            for g, a in zip(two, axes):
                # two unit vectors orthogonal to the rolling axis a
                e1, e2 = _orthonormal_complement(a)
                for e in (e1, e2):
                    rows.append(lay.rot(g))
                    cols.append(np.full(3, col))
                    vals.append(e)
                    col += 1
        report["two_coordinated_spins_pinned"] = int(len(two))
    strain_cols = np.zeros(0, int)
    if strain:
        strain_cols = col + np.arange(lay.n_strain)
        unit_columns(lay.strain0 + np.arange(lay.n_strain))
    P = sp.csr_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(lay.size, col)
    )
    report["n_dof_full"] = lay.size
    report["n_dof_free"] = col
    return Pinning(lay, P, report, strain_cols)


def _two_contact_axes(net: ProbeNetwork, grains: np.ndarray) -> np.ndarray:
    """Unit axis through the two contact points of each 2-coordinated grain."""
    a = net.active
    gi, gj, nn = net.i[a], net.j[a], net.normal[a]
    # outward unit vector from the grain centre to the contact point
    owner = np.concatenate([gi, gj])
    vec = np.concatenate([nn, -nn])
    order = np.argsort(owner, kind="stable")
    owner, vec = owner[order], vec[order]
    start = np.searchsorted(owner, grains)
    d = vec[start + 1] - vec[start]
    norm = np.linalg.norm(d, axis=1)
    bad = norm < 1e-12
    d[bad] = vec[start][bad]  # coincident contact directions cannot happen physically
    return d / np.linalg.norm(d, axis=1)[:, None]


def _orthonormal_complement(a: np.ndarray):
    k = int(np.argmin(np.abs(a)))
    e = np.zeros(3)
    e[k] = 1.0
    e1 = np.cross(a, e)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(a, e1)
