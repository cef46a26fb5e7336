"""The contact network of a state and its pinned degrees of freedom.

Contacts are the pairs with overlap h > 0 of :func:`openmm_gran.network.contacts_of_state`
(the project's one builder). For each contact c = (i, j) with i < j: branch vector
r = x_j + image*L - x_i, unit normal n = r/|r| (from i to j), normal force F_N (elastic, plus
the capillary attraction of bridges), K_N and K_T from the contact law
(:class:`openmm_gran.models.ContactLaw`: K_T = 0 when it is frictionless, mu = 0 or tangential
"none"), tangential force F_T (force by i on j, tangential part) from the state's contact
history when the pair (i, j, image) is listed there, 0 otherwise, and the sliding status
from the law.

Rattlers ([Roux-lectures-1], [Roux-lectures-2], [Roux-review]: grains carrying no force; the backbone is the force
carrying network of the other grains) are removed iteratively by coordination: a grain
cannot carry force in equilibrium with fewer than 2 contacts when contacts are frictional
(two contacts can transmit a force along the line joining them, which is why 2-coordinated
grains enter z** of [Roux-review] Eq. 34), and fewer than d+1 = 4 contacts when they are frictionless
(central forces on a sphere must not all lie in a half-space). Removing a rattler can make its
neighbours rattlers, hence the iteration. Fixed grains are supports, never rattlers;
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
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from openmm_gran.state import State


@dataclass
class ContactNetwork:
    """Contacts of a packing (arrays of length Nc) plus grain data (length N)."""

    radius: np.ndarray          # (N,)
    lengths: np.ndarray         # (3,)
    fixed: np.ndarray           # (N,) bool
    i: np.ndarray               # (Nc,)
    j: np.ndarray
    image: np.ndarray           # (Nc, 3)
    branch: np.ndarray          # r_ij (Nc, 3)
    normal: np.ndarray          # n_ij (Nc, 3)
    overlap: np.ndarray         # h (Nc,)
    kn: np.ndarray              # K_N (Nc,)
    kt: np.ndarray              # K_T (Nc,)
    fn: np.ndarray              # F_N (Nc,)
    ft: np.ndarray              # F_T (Nc, 3), tangential force by i on j
    friction: float = 0.3
    frictional: bool = True     # tangential stiffness and rotations enter
    solid_fraction: float = float("nan")
    young_modulus: float = float("nan")
    poisson_ratio: float = float("nan")
    density: float = float("nan")
    rattler: np.ndarray = field(default=None)   # (N,) bool
    active: np.ndarray = field(default=None)    # (Nc,) bool: contact of the backbone
    position: np.ndarray = field(default=None)  # (N, 3) grain centres (wrapped as stored)
    mass: np.ndarray = field(default=None)      # (N,) kg
    law: object = field(default=None)           # the ContactLaw (openmm_gran.models)
    fcoh: np.ndarray = field(default=None)      # (Nc,) capillary part of fn (N, <= 0)

    @property
    def sliding(self) -> np.ndarray:
        """(Nc,) bool: contacts at the Coulomb limit, decided by the contact law from the
        current forces (repulsive part fn - fcoh, and ft)."""
        if self.law is None or not self.frictional:
            return np.zeros(self.nc, bool)
        fc = np.zeros(self.nc) if self.fcoh is None else self.fcoh
        return self.law.sliding(self.fn - fc, self.ft)

    @property
    def n(self) -> int:
        return len(self.radius)

    @property
    def nc(self) -> int:
        return len(self.i)

    @property
    def volume(self) -> float:
        return float(np.prod(self.lengths))

    @property
    def force(self) -> np.ndarray:
        """Contact forces f_ij = F_N n + F_T (by i on j), (Nc, 3)."""
        return self.fn[:, None] * self.normal + self.ft

    def stress(self) -> np.ndarray:
        """Contact stress (1/V) sum_c f_c r_c (Pa, compression positive, [Roux-review] Eq. 5)."""
        return np.einsum("ca,cb->ab", self.force, self.branch) / self.volume

    def pressure(self) -> float:
        return float(np.trace(self.stress()) / 3.0)

    def coordination_counts(self, active=None) -> np.ndarray:
        a = np.ones(self.nc, bool) if active is None else active
        return (np.bincount(self.i[a], minlength=self.n)
                + np.bincount(self.j[a], minlength=self.n))

    def backbone(self) -> "ContactNetwork":
        """The same network restricted to backbone contacts (grains keep their indices)."""
        a = self.active
        return ContactNetwork(
            self.radius, self.lengths, self.fixed, self.i[a], self.j[a], self.image[a],
            self.branch[a], self.normal[a], self.overlap[a], self.kn[a], self.kt[a],
            self.fn[a], self.ft[a], self.friction, self.frictional, self.solid_fraction,
            self.young_modulus, self.poisson_ratio, self.density, self.rattler.copy(),
            np.ones(int(a.sum()), bool), self.position, self.mass, self.law,
            None if self.fcoh is None else self.fcoh[a])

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
        out = dict(n_grains=n, n_contacts=self.nc, n_backbone_grains=nb,
                   n_backbone_contacts=ncb, coordination=z,
                   backbone_coordination=zs, rattler_fraction=x0,
                   two_coordinated_fraction=x2)
        if self.frictional:
            out["corrected_coordination_zss"] = zs + 2 * x2 / (3 * (1 - x0)) if nb else 0.0
        return out


def contact_network(state: State, tangential: str | None = None,
                    rattler_rule: str | None = None) -> ContactNetwork:
    """Build the contact network of ``state`` and flag its rattlers.

    The contacts, K_N, K_T, forces and the frictionless/sliding status come from the one
    builder :func:`openmm_gran.network.contacts_of_state` and the state's contact law
    (:class:`openmm_gran.models.ContactLaw`). A state whose friction is 0 is frictionless
    whatever its tangential model says.
    tangential: "mindlin" | "linear" | "none" overrides the state's tangential model; with
    "none" (or mu = 0) the network is frictionless (K_T = 0, no rotations, F_T ignored).
    rattler_rule: "frictional" (< 2 contacts) | "frictionless" (< 4 contacts); default follows
    the law.
    """
    import dataclasses

    from openmm_gran.network import contacts_of_state
    from openmm_gran.state import TANGENTIAL_MODELS

    model = state.contact_model
    if tangential is not None:
        if tangential not in TANGENTIAL_MODELS:
            raise ValueError(f"tangential must be one of {TANGENTIAL_MODELS}, got {tangential!r}")
        model = dataclasses.replace(model, tangential=tangential)
    law = model.law()
    c = contacts_of_state(state, law)
    frictional = not law.frictionless
    m0 = int(state.material[0]) if state.n else 0
    net = ContactNetwork(state.radius.copy(), state.lengths.copy(), state.fixed.copy(),
                         c.pairs[:, 0].copy(), c.pairs[:, 1].copy(), c.image, c.branch,
                         c.normal, c.overlap, c.kn, c.kt, c.normal_force, c.tangential_force,
                         float(model.friction), frictional, state.solid_fraction,
                         float(state.materials.young_modulus[m0]),
                         float(state.materials.poisson_ratio[m0]),
                         float(state.materials.density[m0]), position=state.position.copy(),
                         mass=np.asarray(state.mass, float).copy(), law=law,
                         fcoh=c.cohesion_force)
    rule = rattler_rule or ("frictional" if frictional else "frictionless")
    remove_rattlers(net, 2 if rule == "frictional" else 4)
    return net


def remove_rattlers(net: ContactNetwork, min_contacts: int) -> int:
    """Flag rattlers with :func:`openmm_gran.measures.rattlers` (iterative removal of grains
    with fewer than ``min_contacts`` contacts with the remaining grains) and deactivate their
    contacts. Fixed grains are supports, never rattlers: each gets ``min_contacts`` dummy
    self-pairs (i, i) (counted twice by the bincount of measures.rattlers, touching no other
    grain), so they are never removed; contacts between two fixed grains are left out (they
    never deform). Returns the number of rattlers."""
    from openmm_gran.measures import rattlers

    mobile = ~(net.fixed[net.i] & net.fixed[net.j])
    pairs = np.stack([net.i[mobile], net.j[mobile]], axis=1)
    fx = np.flatnonzero(net.fixed)
    if len(fx):
        dummy = np.repeat(fx, min_contacts)
        pairs = np.concatenate([pairs, np.stack([dummy, dummy], axis=1)])
    rattler = rattlers(pairs, net.n, frictionless=min_contacts >= 4, min_contacts=min_contacts)
    rattler &= ~net.fixed
    active = mobile & ~(rattler[net.i] | rattler[net.j])
    net.rattler, net.active = rattler, active
    return int(rattler.sum())


@dataclass
class DofLayout:
    """Column layout of U: translations, rotations (optional), engineering strain (optional)."""

    n: int
    rotations: bool = True
    strain: bool = True

    @property
    def rot0(self) -> int:
        return 3 * self.n

    @property
    def strain0(self) -> int:
        return 3 * self.n * (2 if self.rotations else 1)

    @property
    def size(self) -> int:
        return self.strain0 + (6 if self.strain else 0)

    def trans(self, g):
        return 3 * np.asarray(g)[..., None] + np.arange(3)

    def rot(self, g):
        return self.rot0 + 3 * np.asarray(g)[..., None] + np.arange(3)


@dataclass
class Pinning:
    """Free DOFs as the columns of a sparse basis P (layout.size x n_free): U = P U_free."""

    layout: DofLayout
    basis: sp.csr_matrix
    report: dict
    strain_cols: np.ndarray      # columns of P that are the 6 strain DOFs (empty if none)

    @property
    def n_free(self) -> int:
        return self.basis.shape[1]


def pin(net: ContactNetwork, strain: bool = True, pin_translation: bool = True,
        pin_two_coordinated: bool = True) -> Pinning:
    """Pinned DOF basis of the backbone network (see the module docstring)."""
    rot = net.frictional
    lay = DofLayout(net.n, rotations=rot, strain=strain)
    rows, cols, vals = [], [], []
    col = 0
    counts = net.coordination_counts(net.active)
    alive = ~net.rattler & ~net.fixed
    report = dict(rattlers=int(net.rattler.sum()), fixed_grains=int(net.fixed.sum()),
                  rotations_pinned_frictionless=int(alive.sum()) if not rot else 0,
                  two_coordinated_spins_pinned=0, translation_pinned_grain=None)
    trans_pinned = -1
    if pin_translation and not net.fixed.any() and alive.any():
        cand = np.flatnonzero(alive)
        trans_pinned = int(cand[np.argmax(counts[cand])])
        report["translation_pinned_grain"] = trans_pinned
    free_t = np.flatnonzero(alive & (np.arange(net.n) != trans_pinned))
    for a in range(3):
        rows.append(3 * free_t + a)
        cols.append(col + 3 * np.arange(len(free_t)) + a)
        vals.append(np.ones(len(free_t)))
    col += 3 * len(free_t)
    if rot:
        two = np.flatnonzero(alive & (counts == 2)) if pin_two_coordinated else np.zeros(0, int)
        full = np.flatnonzero(alive & ~np.isin(np.arange(net.n), two))
        for a in range(3):
            rows.append(lay.rot0 + 3 * full + a)
            cols.append(col + 3 * np.arange(len(full)) + a)
            vals.append(np.ones(len(full)))
        col += 3 * len(full)
        if len(two):
            axes = _two_contact_axes(net, two)
            for g, a in zip(two, axes):
                # two unit vectors orthogonal to the rolling axis a
                e1, e2 = _orthonormal_complement(a)
                for e in (e1, e2):
                    rows.append(lay.rot0 + 3 * g + np.arange(3))
                    cols.append(np.full(3, col))
                    vals.append(e)
                    col += 1
        report["two_coordinated_spins_pinned"] = int(len(two))
    strain_cols = np.zeros(0, int)
    if strain:
        rows.append(lay.strain0 + np.arange(6))
        strain_cols = col + np.arange(6)
        cols.append(strain_cols)
        vals.append(np.ones(6))
        col += 6
    P = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(lay.size, col))
    report["n_dof_full"] = lay.size
    report["n_dof_free"] = col
    return Pinning(lay, P, report, strain_cols)


def _two_contact_axes(net: ContactNetwork, grains: np.ndarray) -> np.ndarray:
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
    d[bad] = vec[start][bad]       # coincident contact directions cannot happen physically
    return d / np.linalg.norm(d, axis=1)[:, None]


def _orthonormal_complement(a: np.ndarray):
    k = int(np.argmin(np.abs(a)))
    e = np.zeros(3); e[k] = 1.0
    e1 = np.cross(a, e); e1 /= np.linalg.norm(e1)
    return e1, np.cross(a, e1)
