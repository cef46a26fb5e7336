"""The contacts of a packing: one type (`ContactNetwork`), one builder per source (a state
file's `State`, or the engine's running `Dynamics`), and the periodic geometry in one place.

Conventions (SI): a contact is a pair i < j with the periodic ``image`` of j relative to i;
its branch vector is r = x_j + image∘L - x_i (m), its normal n = r/|r| (from i to j), its
overlap h = R_i + R_j - |r| (m, > 0 in contact). Forces are exerted by i on j (N):
``normal_force`` is the net normal component F.n (repulsion positive; elastic + viscous +
cohesion), ``cohesion_force`` its capillary part (<= 0), ``tangential_force`` the rest.
K_N, K_T (N/m) and the sliding status come from the contact law
(:class:`openmm_gran.contact.ContactLaw`), never from rules of their own. With rolling or
twisting resistance the contacts also carry that history as the engine keeps it: the rolling
displacement u_r (m, (Nc, 3)) and the twist angle theta (rad, (Nc,)) of
openmm_gran.contact.rolling and .twisting (zeros without it, or for pairs the history does not
list).

Used by the engine (`Simulation.contacts`), the measures (`openmm_gran.analysis.measures`) and the
probes (`probes.network`, which adds rattlers and the pinning).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from openmm_gran.engine.neighbors import find_pairs

if TYPE_CHECKING:  # the annotations only
    from openmm_gran.contact.law import ContactLaw
    from openmm_gran.engine.backends.base import Dynamics
    from openmm_gran.state.state import State


# ---------------------------------------------------------------- periodic geometry
def wrap(x: np.ndarray, lengths: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions (m) wrapped into [0, L) (``lengths`` L of the cell, m) and the integer
    shifts removed: x = x_w + shift∘L."""
    shift = np.floor(x / lengths).astype(np.int64)
    return x - shift * lengths, shift


def branch_vectors(
    x: np.ndarray, lengths: np.ndarray, i: np.ndarray, j: np.ndarray, image: np.ndarray
) -> np.ndarray:
    """r = x_j + image∘L - x_i (m), (P, 3)."""
    return x[j] + np.asarray(image) * lengths - x[i]


def overlap_from_branch(
    r: np.ndarray, ri: np.ndarray, rj: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(h, |r|) (m) of the branch vectors ``r`` (m) of grains of radii ``ri``, ``rj`` (m):
    h = R_i + R_j - |r| computed as (s^2 - |r|^2)/(s + |r|), which avoids the cancellation
    of the direct difference."""
    d2 = np.einsum("...k,...k->...", r, r)
    d = np.sqrt(d2)
    s = ri + rj
    return (s * s - d2) / (s + d), d


def pair_keys(i: np.ndarray, j: np.ndarray, image: np.ndarray, n: int) -> np.ndarray:
    """One int64 key per pair (i, j, image) for exact matching of contact lists."""
    from openmm_gran.state.state import StateError

    image = np.asarray(image, np.int64).reshape(-1, 3)
    if image.size and np.abs(image).max() >= 32:
        raise StateError("periodic image index out of range (positions far outside the cell)")
    code = ((image[:, 0] + 32) * 64 + (image[:, 1] + 32)) * 64 + (image[:, 2] + 32)
    return (np.asarray(i, np.int64) * n + np.asarray(j, np.int64)) * (64**3) + code


def lookup(keys_old: np.ndarray, keys_new: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each old key: (position in keys_new, found)."""
    keys_old = np.asarray(keys_old, np.int64)
    keys_new = np.asarray(keys_new, np.int64)
    if len(keys_new) == 0:
        return np.zeros(len(keys_old), np.int64), np.zeros(len(keys_old), bool)
    order = np.argsort(keys_new, kind="stable")
    sorted_new = keys_new[order]
    pos = np.clip(np.searchsorted(sorted_new, keys_old), 0, len(sorted_new) - 1)
    return order[pos], sorted_new[pos] == keys_old


def match_pairs(
    hi: np.ndarray,
    hj: np.ndarray,
    himage: np.ndarray,
    i: np.ndarray,
    j: np.ndarray,
    image: np.ndarray,
    n: int,
) -> np.ndarray:
    """Row of the list (hi, hj, himage) holding each pair (i, j, image), -1 if absent."""
    pos, found = lookup(pair_keys(i, j, image, n), pair_keys(hi, hj, himage, n))
    return np.where(found, pos, -1)


# ---------------------------------------------------------------- the network
@dataclass
class ContactNetwork:
    """The contacts (h > 0) of a packing, one row per contact (see the module docstring).

    pairs (Nc, 2) int, i < j; image (Nc, 3) int; branch (Nc, 3) m; normal (Nc, 3);
    overlap (Nc,) m; normal_force (Nc,) N (net); cohesion_force (Nc,) N; tangential_force
    (Nc, 3) N; sliding (Nc,) bool; kn, kt (Nc,) N/m; alpha_t (Nc,) -; plus n_grains, the
    Coulomb coefficient ``friction``, ``frictionless`` and the cell ``volume`` (m^3).
    ``rolling_displacement`` (Nc, 3) m and ``twist_angle`` (Nc,) rad: the rolling and
    twisting history (module doc; zeros when there is none).

    ``dimension`` is 3, or 2 for disks: a 2D network keeps the same (Nc, 3) arrays with
    every z component 0 (the disks lie in the plane z = 0; rotations are about z), and its
    ``volume`` is the cell area (m^2), so that `stress` is a force per unit length (N/m).
    """

    n_grains: int
    pairs: np.ndarray
    image: np.ndarray
    branch: np.ndarray
    normal: np.ndarray
    overlap: np.ndarray
    normal_force: np.ndarray
    tangential_force: np.ndarray
    alpha_t: np.ndarray
    friction: float
    volume: float
    kn: np.ndarray | None = None
    kt: np.ndarray | None = None
    cohesion_force: np.ndarray | None = None
    sliding: np.ndarray | None = None
    frictionless: bool = False
    dimension: int = 3
    rolling_displacement: np.ndarray | None = None
    twist_angle: np.ndarray | None = None

    def __post_init__(self):
        nc = len(self.pairs)
        for name in ("kn", "kt", "cohesion_force", "twist_angle"):
            if getattr(self, name) is None:
                setattr(self, name, np.zeros(nc))
        if self.sliding is None:
            self.sliding = np.zeros(nc, bool)
        if self.rolling_displacement is None:
            self.rolling_displacement = np.zeros((nc, 3))

    @property
    def n_contacts(self) -> int:
        """The number of contacts Nc."""
        return len(self.pairs)

    def __len__(self) -> int:
        return len(self.pairs)

    @property
    def force(self) -> np.ndarray:
        """Total contact forces F_N n + F_T (by i on j), (Nc, 3) N."""
        return self.normal_force[:, None] * self.normal + self.tangential_force

    @property
    def repulsive_force(self) -> np.ndarray:
        """Normal force without the capillary attraction (N), the one Coulomb caps."""
        return self.normal_force - self.cohesion_force

    def stress(self) -> np.ndarray:
        """Contact stress (1/V) sum_c F_c ⊗ r_c (Pa, compression positive; V the area and
        the stress in N/m for disks)."""
        return np.einsum("ca,cb->ab", self.force, self.branch) / self.volume

    def subset(self, keep: np.ndarray) -> ContactNetwork:
        """The network restricted to the contacts where ``keep`` (bool (Nc,)) is true."""
        keep = np.asarray(keep, bool)
        return ContactNetwork(
            self.n_grains,
            self.pairs[keep],
            self.image[keep],
            self.branch[keep],
            self.normal[keep],
            self.overlap[keep],
            self.normal_force[keep],
            self.tangential_force[keep],
            self.alpha_t[keep],
            self.friction,
            self.volume,
            self.kn[keep],
            self.kt[keep],
            self.cohesion_force[keep],
            self.sliding[keep],
            self.frictionless,
            self.dimension,
            self.rolling_displacement[keep],
            self.twist_angle[keep],
        )


def _finish(
    law, n_grains, i, j, image, r, h, dist, consts, fn_net, ft, fcoh, volume, dimension=3, rt=None
):
    """The ContactNetwork of the touching pairs; ``rt``: their (rolling displacement,
    twist angle), or None (zeros)."""
    n = r / np.where(dist > 0, dist, 1.0)[:, None]
    kn, kt = law.stiffness(h, consts)
    if law.frictionless:
        ft = np.zeros_like(ft)
    sliding = law.sliding(fn_net - fcoh, ft)
    return ContactNetwork(
        int(n_grains),
        np.stack([i, j], axis=1).astype(np.int64),
        np.asarray(image, np.int64).reshape(-1, 3),
        r,
        n,
        h,
        fn_net,
        ft,
        np.asarray(consts.alpha_t, float),
        law.friction,
        float(volume),
        kn,
        kt,
        fcoh,
        sliding,
        law.frictionless,
        int(dimension),
        *((None, None) if rt is None else rt),
    )


def contacts_of_state(state: State, law: ContactLaw | None = None) -> ContactNetwork:
    """All touching pairs (h > 0) of a `State`, with their geometry and forces.

    Normal forces are the elastic ones of the law (a state file stores no velocities of the
    contacts, so no damping) plus the capillary force of the bridges; tangential forces come
    from ``state.contacts``, matched on (i, j, image) and projected on the contact plane
    (listed pairs that no longer touch are ignored). ``law`` defaults to the state's own
    (`state.contact_model.law()`): pass another to probe the same packing with another law.
    """
    from openmm_gran.state.planar import embedded_contacts, embedded_geometry

    law = state.contact_model.law() if law is None else law
    x, L = embedded_geometry(state)  # a 2D state at z = 0 (openmm_gran.state.planar)
    i, j, img, _ = find_pairs(x, state.radius, L, 0.0)
    r = branch_vectors(x, L, i, j, img)
    h, dist = overlap_from_branch(r, state.radius[i], state.radius[j])
    keep = h > 0
    i, j, img, r, h, dist = i[keep], j[keep], img[keep], r[keep], h[keep], dist[keep]
    consts = law.pair_constants(i, j, state.radius, state.material, state.materials, state.mass)
    fcoh = law.cohesion_force(h, np.ones(len(h), bool), consts)
    fn = law.normal_force(h, consts.hertz) + fcoh
    ft = np.zeros((len(i), 3))
    rt = None
    hist = state.contacts
    if len(hist) and len(i):
        if getattr(state, "dimension", 3) == 2:
            h_pairs, h_image, h_tf = embedded_contacts(hist)
        else:
            h_pairs, h_image, h_tf = hist.pairs, hist.image, hist.tangential_force
        q = match_pairs(h_pairs[:, 0], h_pairs[:, 1], h_image, i, j, img, state.n)
        hit = q >= 0
        s = np.asarray(h_tf, float)[q[hit]]
        nh = r[hit] / dist[hit, None]
        ft[hit] = s - np.einsum("ca,ca->c", s, nh)[:, None] * nh
        rt = _rolling_history(state.extras, q, hit, len(i))
    return _finish(
        law,
        state.n,
        i,
        j,
        img,
        r,
        h,
        dist,
        consts,
        fn,
        ft,
        fcoh,
        state.volume,
        getattr(state, "dimension", 3),
        rt,
    )


def _rolling_history(extras: dict, q: np.ndarray, hit: np.ndarray, nc: int):
    """(rolling displacement (nc, 3) m, twist angle (nc,) rad) of the contacts from a state's
    /contacts/rolling_displacement and /contacts/twist_angle (rows q[hit] of the state's
    contact history, as its tangential forces; stored values unchanged, the engine projects
    u_r on the contact plane itself), zeros where absent; None when the state has neither."""
    su = extras.get("contacts/rolling_displacement")
    st = extras.get("contacts/twist_angle")
    if su is None and st is None:
        return None
    ur, tw = np.zeros((nc, 3)), np.zeros(nc)
    if su is not None:
        ur[hit] = np.asarray(su, float).reshape(-1, 3)[q[hit]]
    if st is not None:
        tw[hit] = np.asarray(st, float).reshape(-1)[q[hit]]
    return ur, tw


def contacts_of_dynamics(
    d: Dynamics, law: ContactLaw, n_grains: int, dimension: int = 3
) -> ContactNetwork:
    """The touching pairs of the engine's state `Dynamics` (forces of the last step, the
    viscous part included). ``dimension`` 2: the disks of a 2D run (z = 0), whose network
    volume is the cell area L1 L2 (m^2)."""
    r = d.rb
    h, dist = overlap_from_branch(r, d.consts.ri, d.consts.rj)
    t = h > 0
    n = r[t] / dist[t, None]
    fc = d.fc[t]
    fn = np.einsum("ij,ij->i", fc, n)
    ft = fc - fn[:, None] * n
    consts = _subset_consts(d.consts, t)
    fcoh = law.cohesion_force(h[t], np.ones(int(t.sum()), bool), consts)
    return _finish(
        law,
        n_grains,
        d.pi[t],
        d.pj[t],
        d.img[t],
        r[t],
        h[t],
        dist[t],
        consts,
        fn,
        ft,
        fcoh,
        float(np.prod(np.asarray(d.lengths)[: int(dimension)])),
        dimension,
        _dynamics_rolling_history(d, t),
    )


def _dynamics_rolling_history(d: Dynamics, touching: np.ndarray):
    """The engine's (rolling displacement, twist angle) of the touching pairs, or None
    without rolling and twisting resistance."""
    from openmm_gran.engine.backends.base import ROLLING_KEY, TWIST_KEY

    ur, tw = d.extras.get(ROLLING_KEY), d.extras.get(TWIST_KEY)
    if ur is None and tw is None:
        return None
    n = int(np.sum(touching))
    ur = np.zeros((n, 3)) if ur is None else np.asarray(ur, float).reshape(-1, 3)[touching]
    tw = np.zeros(n) if tw is None else np.asarray(tw, float).reshape(-1)[touching]
    return ur, tw


def bridges_of_dynamics(d: Dynamics) -> tuple[np.ndarray, np.ndarray]:
    """(pairs (B, 2), image (B, 3)) of the distant bridged pairs (h <= 0, non-zero force)."""
    h, _ = overlap_from_branch(d.rb, d.consts.ri, d.consts.rj)
    b = (h <= 0) & np.any(d.fc != 0, axis=1)
    return np.stack([d.pi[b], d.pj[b]], axis=1), d.img[b]


def _subset_consts(c, keep):
    import dataclasses

    return dataclasses.replace(
        c, **{f.name: np.asarray(getattr(c, f.name))[keep] for f in dataclasses.fields(c)}
    )
