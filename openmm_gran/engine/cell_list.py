"""The compiled cell-list search of :func:`openmm_gran.engine.neighbors.find_pairs` (Numba).

Kept apart so that importing :mod:`openmm_gran.engine.neighbors` does not import Numba (the probes
and state validation use the SciPy k-d tree path and never load it).
"""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True, inline="always")
def _bin_of(w, L, nbin):
    """Bin (bx, by, bz) of a wrapped position w."""
    bx = min(max(int(w[0] / L[0] * nbin[0]), 0), nbin[0] - 1)
    by = min(max(int(w[1] / L[1] * nbin[1]), 0), nbin[1] - 1)
    bz = min(max(int(w[2] / L[2] * nbin[2]), 0), nbin[2] - 1)
    return bx, by, bz


@nb.njit(cache=True)
def _offsets(n):
    """Distinct neighbour-bin offsets along an axis of n bins."""
    if n >= 3:
        return np.array([-1, 0, 1], np.int64)
    if n == 2:
        return np.array([0, 1], np.int64)
    return np.array([0], np.int64)


@nb.njit(cache=True)
def _scan(
    i, x, wrapped, radius, L, skin, nbin, ox, oy, oz, start, members, fill, out_j, out_img, out_d
):
    """Pairs (i, j > i) of grain i from its neighbour bins (offsets ox, oy, oz); written
    from fill on when out_j has room, counted anyway; returns the count.

    Candidates are tested on the wrapped positions, shifted by the period where the bin
    offset crosses the boundary of the cell (axes of three bins or more) or by the nearest
    image (axes of one or two bins); the pairs found are then measured exactly as the
    k-d tree search did: image = -rint((x_j - x_i)/L) from the positions as given."""
    b0, b1, b2 = _bin_of(wrapped[i], L, nbin)
    wi0 = wrapped[i, 0]
    wi1 = wrapped[i, 1]
    wi2 = wrapped[i, 2]
    k = 0
    for dx in ox:
        bx, sx = _neighbour_bin(b0, dx, nbin[0], L[0])
        for dy in oy:
            by, sy = _neighbour_bin(b1, dy, nbin[1], L[1])
            for dz in oz:
                bz, sz = _neighbour_bin(b2, dz, nbin[2], L[2])
                cell = (bx * nbin[1] + by) * nbin[2] + bz
                for m in range(start[cell], start[cell + 1]):
                    j = members[m]
                    if j <= i:
                        continue
                    reach = radius[i] + radius[j] + skin
                    r0 = _nearest(wrapped[j, 0] + sx - wi0, nbin[0], L[0])
                    r1 = _nearest(wrapped[j, 1] + sy - wi1, nbin[1], L[1])
                    r2 = _nearest(wrapped[j, 2] + sz - wi2, nbin[2], L[2])
                    # margin: the wrapped positions carry the rounding of the wrap
                    if r0 * r0 + r1 * r1 + r2 * r2 >= (reach * (1.0 + 1e-9)) ** 2:
                        continue
                    d2 = 0.0
                    for a in range(3):
                        d = x[j, a] - x[i, a]
                        im = -np.rint(d / L[a])
                        r = d + im * L[a]
                        d2 += r * r
                    dist = np.sqrt(d2)
                    if dist < reach:
                        if out_j.shape[0] > 0:
                            q = fill + k
                            out_j[q] = j
                            for a in range(3):
                                out_img[q, a] = int(-np.rint((x[j, a] - x[i, a]) / L[a]))
                            out_d[q] = dist
                        k += 1
    return k


@nb.njit(cache=True, inline="always")
def _neighbour_bin(b, d, n, L):
    """Bin b + d along an axis of n bins, and the shift of its positions (0, +-L) that
    brings them next to bin b (0 with fewer than three bins: `_nearest` decides)."""
    q = b + d
    if n < 3:
        return q % n, 0.0
    if q < 0:
        return q + n, -L
    if q >= n:
        return q - n, L
    return q, 0.0


@nb.njit(cache=True, inline="always")
def _nearest(r, n, L):
    """The nearest image of a coordinate difference along an axis of fewer than three
    bins (with three or more, the shift of `_neighbour_bin` already made it)."""
    if n < 3:
        return r - L * np.rint(r / L)
    return r


@nb.njit(cache=True)
def _bin_sort(wrapped, L, nbin, N, ncell):
    """The bins: counting sort of the grains (members of bin c: members[start[c]:start[c+1]],
    ascending)."""
    cell_of = np.empty(N, np.int64)
    start = np.zeros(ncell + 1, np.int64)
    for i in range(N):
        b0, b1, b2 = _bin_of(wrapped[i], L, nbin)
        c = (b0 * nbin[1] + b1) * nbin[2] + b2
        cell_of[i] = c
        start[c + 1] += 1
    for c in range(ncell):
        start[c + 1] += start[c]
    members = np.empty(N, np.int64)
    pos = start[:-1].copy()
    for i in range(N):
        c = cell_of[i]
        members[pos[c]] = i
        pos[c] += 1
    return start, members


@nb.njit(cache=True, inline="always")
def _sort_slice(out_j, out_img, out_d, c0, c1):
    """Insertion sort of the slice c0:c1 of the pairs by j (a few pairs per grain)."""
    for q in range(c0 + 1, c1):
        jq = out_j[q]
        iq0 = out_img[q, 0]
        iq1 = out_img[q, 1]
        iq2 = out_img[q, 2]
        dq = out_d[q]
        r = q - 1
        while r >= c0 and out_j[r] > jq:
            out_j[r + 1] = out_j[r]
            out_img[r + 1, 0] = out_img[r, 0]
            out_img[r + 1, 1] = out_img[r, 1]
            out_img[r + 1, 2] = out_img[r, 2]
            out_d[r + 1] = out_d[r]
            r -= 1
        out_j[r + 1] = jq
        out_img[r + 1, 0] = iq0
        out_img[r + 1, 1] = iq1
        out_img[r + 1, 2] = iq2
        out_d[r + 1] = dq


@nb.njit(cache=True, parallel=True)
def _cell_pairs(x, wrapped, radius, L, skin, nbin):
    N = x.shape[0]
    ncell = nbin[0] * nbin[1] * nbin[2]
    start, members = _bin_sort(wrapped, L, nbin, N, ncell)
    # count, then fill (each grain's pairs in its own slice), then sort each slice by j
    ox = _offsets(nbin[0])
    oy = _offsets(nbin[1])
    oz = _offsets(nbin[2])
    none_j = np.empty(0, np.int64)
    none_img = np.empty((0, 3), np.int64)
    none_d = np.empty(0)
    count = np.zeros(N + 1, np.int64)
    for i in nb.prange(N):
        count[i + 1] = _scan(
            i,
            x,
            wrapped,
            radius,
            L,
            skin,
            nbin,
            ox,
            oy,
            oz,
            start,
            members,
            0,
            none_j,
            none_img,
            none_d,
        )
    for i in range(N):
        count[i + 1] += count[i]
    P = count[N]
    out_i = np.empty(P, np.int64)
    out_j = np.empty(P, np.int64)
    out_img = np.empty((P, 3), np.int64)
    out_d = np.empty(P)
    for i in nb.prange(N):
        c0 = count[i]
        _scan(
            i,
            x,
            wrapped,
            radius,
            L,
            skin,
            nbin,
            ox,
            oy,
            oz,
            start,
            members,
            c0,
            out_j,
            out_img,
            out_d,
        )
        c1 = count[i + 1]
        for q in range(c0, c1):
            out_i[q] = i
        _sort_slice(out_j, out_img, out_d, c0, c1)
    return out_i, out_j, out_img, out_d
