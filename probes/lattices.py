"""Regular packings of equal Hertzian spheres in periodic cells (test and benchmark states).

``simple_cubic(n, radius, overlap)`` and ``fcc(n, radius, overlap)`` return a
:class:`openmm_gran.state.state.State` with n x n x n cubic unit cells whose nearest neighbours
overlap by ``overlap`` (m), glass by default, no tangential history.
"""

from __future__ import annotations

import numpy as np

from openmm_gran.state.state import ContactModel, Materials, State


def _state(pos, radius, L, tangential, materials):
    n = len(pos)
    return State(
        radius=np.full(n, radius),
        position=pos,
        cell=np.diag([L, L, L]),
        materials=materials or Materials.glass(),
        contact_model=ContactModel(friction=0.3, tangential=tangential),
    )


def simple_cubic(
    n: int,
    radius: float = 0.5e-3,
    overlap: float = 1e-7,
    tangential: str = "mindlin",
    materials: Materials | None = None,
) -> State:
    """n^3 spheres of ``radius`` (m) on a simple cubic lattice of spacing 2R - ``overlap``
    (m) in a periodic cube: z = 6, every contact overlapping by ``overlap``."""
    a = 2 * radius - overlap
    g = np.arange(n) * a + 0.5 * a
    pos = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    return _state(pos, radius, n * a, tangential, materials)


def fcc(
    n: int,
    radius: float = 0.5e-3,
    overlap: float = 1e-7,
    tangential: str = "mindlin",
    materials: Materials | None = None,
) -> State:
    """4 n^3 spheres of ``radius`` (m) on a face-centred cubic lattice whose nearest
    neighbours (distance 2R - ``overlap``, m) overlap by ``overlap``: z = 12."""
    d = 2 * radius - overlap
    a = np.sqrt(2.0) * d
    basis = np.array([[0, 0, 0], [0.5, 0.5, 0], [0.5, 0, 0.5], [0, 0.5, 0.5]])
    g = np.arange(n)
    cells = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    pos = ((cells[:, None, :] + basis[None]) * a).reshape(-1, 3) + 0.25 * a
    return _state(pos, radius, n * a, tangential, materials)


def random_tree(
    n: int,
    radius: float = 0.5e-3,
    overlap: float = 1e-7,
    seed: int = 0,
    box: float = 1.0,
    tangential: str = "mindlin",
) -> State:
    """A random open chain/tree of n touching spheres of ``radius`` (m) in a large cubic
    cell of side ``box`` (m) (no loops, no periodic contacts): grain k > 0 touches one
    earlier grain, with the ``overlap`` (m) h = 2R - distance; grains that would touch
    other grains are re-drawn."""
    rng = np.random.default_rng(seed)
    d = 2 * radius - overlap
    pos = [np.full(3, 0.5 * box)]
    while len(pos) < n:
        parent = pos[rng.integers(len(pos))]
        v = rng.normal(size=3)
        v /= np.linalg.norm(v)
        x = parent + d * v
        dist = np.linalg.norm(np.array(pos) - x, axis=1)
        if np.sum(dist < 2 * radius + 0.05 * radius) == 1:
            pos.append(x)
    return _state(np.array(pos), radius, box, tangential, None)


def tile(state: State, reps: tuple[int, int, int] = (2, 2, 2)) -> State:
    """The periodic state repeated reps[a] times along each (orthorhombic) cell axis: grains,
    velocities and materials copied, the contact history (if any) dropped (tangential forces
    start from zero, as in the benchmark states)."""
    reps = np.asarray(reps, int)
    L = np.diag(state.cell)
    if not np.allclose(state.cell, np.diag(L)):
        raise ValueError("tile: orthorhombic cells only")
    g = np.stack(np.meshgrid(*[np.arange(r) for r in reps], indexing="ij"), -1).reshape(-1, 3)
    shift = (g * L)[:, None, :]
    k = len(g)

    def rep(a):
        return np.concatenate([np.asarray(a)] * k)

    return State(
        radius=rep(state.radius),
        position=(state.position[None] + shift).reshape(-1, 3),
        cell=np.diag(L * reps),
        velocity=rep(state.velocity),
        angular_velocity=rep(state.angular_velocity),
        material=rep(state.material),
        fixed=rep(state.fixed),
        materials=state.materials,
        contact_model=state.contact_model,
    )
