"""Initial configurations: granular gases of non-overlapping spheres in a periodic cube
(`granular_gas`) or of disks in a periodic square or rectangle (`granular_gas_2d`), by
random sequential addition."""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from openmm_gran.state.state import ContactModel, Materials, State


@nb.njit(cache=True)
def _rsa(radius, L, seed, max_tries, offsets):
    """Random sequential addition in a periodic box of lengths L (d,), d = 2 or 3, with a
    cell grid (``offsets``: the 3^d neighbour-cell offsets); returns (positions, number
    placed)."""
    np.random.seed(seed)
    n = radius.shape[0]
    d = offsets.shape[1]
    x = np.zeros((n, d))
    cmax = 2.0 * radius.max()
    nc = np.empty(d, np.int64)
    size = np.empty(d)
    ncell = 1
    for a in range(d):
        nc[a] = max(1, int(L[a] / cmax))
        size[a] = L[a] / nc[a]
        ncell *= nc[a]
    head = -np.ones(ncell, np.int64)
    nxt = -np.ones(n, np.int64)
    ci = np.empty(d, np.int64)
    for k in range(n):
        placed = False
        for _ in range(max_tries):
            p = np.random.random(d) * L
            for a in range(d):
                ci[a] = int(p[a] / size[a]) % nc[a]
            ok = True
            for o in range(offsets.shape[0]):
                cell = 0
                for a in range(d):
                    cell = cell * nc[a] + (ci[a] + offsets[o, a]) % nc[a]
                m = head[cell]
                while m >= 0:
                    d2 = 0.0
                    for a in range(d):
                        dd = x[m, a] - p[a]
                        dd -= L[a] * np.rint(dd / L[a])
                        d2 += dd * dd
                    s = radius[m] + radius[k]
                    if d2 < s * s:
                        ok = False
                        break
                    m = nxt[m]
                if not ok:
                    break
            if ok:
                x[k] = p
                cell = 0
                for a in range(d):
                    cell = cell * nc[a] + ci[a]
                nxt[k] = head[cell]
                head[cell] = k
                placed = True
                break
        if not placed:
            return x, k
    return x, n


def _offsets(d: int) -> np.ndarray:
    import itertools

    return np.array(list(itertools.product((-1, 0, 1), repeat=d)), np.int64)


def _diameters(n, diameter, polydispersity, rng):
    if not 0 <= polydispersity < 1:
        raise ValueError(f"polydispersity must be in [0, 1), got {polydispersity}")
    if not (np.isfinite(diameter) and diameter > 0):
        raise ValueError(f"diameter must be > 0 m, got {diameter}")
    return (
        diameter * (1 + polydispersity * (2 * rng.random(n) - 1))
        if polydispersity
        else np.full(n, float(diameter))
    )


def granular_gas(
    n: int,
    solid_fraction: float = 0.3,
    diameter: float = 1e-3,
    polydispersity: float = 0.0,
    seed: int = 0,
    materials: Materials | None = None,
    contact_model: ContactModel | None = None,
) -> State:
    """n spheres at random non-overlapping positions in a periodic cube, at rest.

    diameter: mean diameter (m); polydispersity: diameters uniform in
    [d(1-p), d(1+p)] (0 = monodisperse); solid_fraction up to ~0.37 (the random sequential
    addition limit is ~0.38 for monodisperse spheres). Defaults: glass, mu = 0.3.
    """
    if n < 1:
        raise ValueError(f"number of grains must be >= 1, got {n}")
    if not 0 < solid_fraction <= 0.37:
        raise ValueError(f"gas solid fraction must be in (0, 0.37], got {solid_fraction}")
    rng = np.random.default_rng(seed)
    d = _diameters(n, diameter, polydispersity, rng)
    radius = np.sort(d / 2)[::-1].copy()  # big first: RSA succeeds more easily
    volume = (4 / 3) * math.pi * np.sum(radius**3) / solid_fraction
    L = volume ** (1 / 3)
    x, placed = _rsa(radius, np.full(3, L), int(seed) % (2**31), 1000000, _offsets(3))
    if placed < n:
        raise RuntimeError(
            f"could only place {placed} of {n} grains at solid fraction "
            f"{solid_fraction}; use a lower one"
        )
    perm = rng.permutation(n)
    return State(
        radius=radius[perm],
        position=x[perm],
        cell=np.diag([L, L, L]),
        materials=materials or Materials.glass(),
        contact_model=contact_model or ContactModel(0.3, 0.0, "mindlin"),
    )


def granular_gas_2d(
    n: int,
    contact_model: ContactModel,
    packing_fraction: float = 0.3,
    diameter: float = 1e-3,
    polydispersity: float = 0.0,
    seed: int = 0,
    aspect_ratio: float = 1.0,
    materials: Materials | None = None,
) -> State:
    """n disks at random non-overlapping positions in a periodic rectangle, at rest: a 2D
    `State` (dimension 2).

    contact_model: the 2D law (e.g. ``ContactModel.linear(K_N)``; required: the disks'
    stiffness sets kappa = K_N/P); packing_fraction: sum pi R^2 / A, up to 0.5 (random
    sequential addition jams at ~0.547 for monodisperse disks); diameter: mean diameter
    (m); polydispersity p: diameters uniform in [d(1-p), d(1+p)] (p = 0.3 gives radii
    uniform between R_min and R_max = 13 R_min/7, the samples of [Roux-review] Sect. 6);
    aspect_ratio: L2/L1 (1: a square); materials: default `Materials.disks()` (areal
    density 1 kg/m^2).
    """
    if n < 1:
        raise ValueError(f"number of disks must be >= 1, got {n}")
    if not 0 < packing_fraction <= 0.5:
        raise ValueError(f"gas packing fraction must be in (0, 0.5], got {packing_fraction}")
    if not (np.isfinite(aspect_ratio) and aspect_ratio > 0):
        raise ValueError(f"aspect ratio must be > 0, got {aspect_ratio}")
    rng = np.random.default_rng(seed)
    d = _diameters(n, diameter, polydispersity, rng)
    radius = np.sort(d / 2)[::-1].copy()  # big first: RSA succeeds more easily
    area = math.pi * np.sum(radius**2) / packing_fraction
    L1 = math.sqrt(area / aspect_ratio)
    L = np.array([L1, aspect_ratio * L1])
    if np.any(L <= 2 * radius.max()):
        raise ValueError(
            f"cell {L} m is too small for disks of diameter "
            f"{2 * radius.max():.3g} m: use more disks or a smaller aspect ratio"
        )
    x, placed = _rsa(radius, L, int(seed) % (2**31), 1000000, _offsets(2))
    if placed < n:
        raise RuntimeError(
            f"could only place {placed} of {n} disks at packing fraction "
            f"{packing_fraction}; use a lower one"
        )
    perm = rng.permutation(n)
    st = State(
        radius=radius[perm],
        position=x[perm],
        cell=np.diag(L),
        materials=materials or Materials.disks(),
        contact_model=contact_model,
        dimension=2,
    )
    st.validate()
    return st
