"""2D (disks) as the planar case of the 3D engine.

A 2D `State` (``dimension = 2``; docs/FORMATS.md section 5) is run by the 3D engine as it
is in LAMMPS with ``dimension 2`` + ``fix enforce2d``: the disks lie in the plane z = 0,
their velocities have no z component and their angular velocities point along z. With
every z position, z velocity and x/y angular velocity exactly 0, a contact between two
disks has its branch vector, normal, relative displacement and tangential force in the
plane, so its force has an exactly zero z component and its torque exactly zero x and y
components in IEEE arithmetic (the products that would make them are products by exact
zeros): the kernels keep the motion exactly planar without a change (tested).

The third cell length is a fixed *thickness*, `thickness(radius, reach)`, large enough
that no disk meets its own z-image or another's through the neighbour search (four times
the largest reach 2 R_max + cutoff); it never enters the physics: every volume of 2D is the
cell area L1 L2 (stress in N/m, packing fraction sum pi R^2 / A, kinetic stress, servo), and
its strain rate is 0.

This module holds the conversions both ways (``embed_*``: 2D arrays -> the engine's 3D
arrays; ``project_*``: back), shared by the engine, the contact-network builders and the
state checks.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # the annotations only
    from openmm_gran.state.state import Contacts, State

#: thickness of the embedding cell in units of the largest reach 2 R_max + cutoff
THICKNESS_FACTOR = 4.0


def thickness(radius: np.ndarray, reach: float = 0.0) -> float:
    """Third cell length (m) of a 2D state in the engine: THICKNESS_FACTOR (2 R_max +
    reach), with reach the candidate cutoff beyond contact (skin + interaction range, m)."""
    return float(THICKNESS_FACTOR * (2.0 * float(np.max(radius)) + float(reach)))


def embed_vectors(a: np.ndarray) -> np.ndarray:
    """(N, 2) in-plane vectors -> (N, 3) with z = 0 (positions, velocities, forces)."""
    a = np.asarray(a, float)
    out = np.zeros((len(a), 3), dtype=a.dtype)
    out[:, :2] = a
    return out


def embed_images(img: np.ndarray) -> np.ndarray:
    """(Nc, 2) periodic images -> (Nc, 3) int with z image 0."""
    img = np.asarray(img, np.int64).reshape(-1, 2)
    out = np.zeros((len(img), 3), np.int64)
    out[:, :2] = img
    return out


def embed_angular(w: np.ndarray) -> np.ndarray:
    """(N,) angular velocities about z -> (N, 3) vectors (0, 0, w)."""
    w = np.asarray(w, float).reshape(-1)
    out = np.zeros((len(w), 3))
    out[:, 2] = w
    return out


def embed_lengths(lengths: np.ndarray, radius: np.ndarray, reach: float = 0.0) -> np.ndarray:
    """(L1, L2) -> (L1, L2, thickness) (m)."""
    L = np.asarray(lengths, float).reshape(-1)
    return np.array([L[0], L[1], thickness(radius, reach)])


def embedded_geometry(state: State, reach: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(positions (N, 3), lengths (3,)) of a state as the 3D neighbour search needs them:
    a 3D state's own, a 2D state's embedded at z = 0 in a cell of `thickness`."""
    if getattr(state, "dimension", 3) == 3:
        return state.position, state.lengths
    return embed_vectors(state.position), embed_lengths(state.lengths, state.radius, reach)


def embedded_contacts(contacts: Contacts) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(pairs, image (Nc, 3), tangential_force (Nc, 3)) of a 2D state's contact history."""
    return (
        contacts.pairs,
        embed_images(contacts.image),
        embed_vectors(np.asarray(contacts.tangential_force, float).reshape(-1, 2)),
    )


def project_vectors(a: np.ndarray) -> np.ndarray:
    """(N, 3) -> (N, 2): the in-plane components."""
    return np.asarray(a)[:, :2].copy()


def project_angular(w: np.ndarray) -> np.ndarray:
    """(N, 3) -> (N,): the z component (rad/s)."""
    return np.asarray(w)[:, 2].copy()
