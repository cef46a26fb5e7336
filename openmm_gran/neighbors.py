"""Candidate contact pairs in an orthorhombic periodic cell.

``find_pairs(x, radius, lengths, skin)`` returns every pair (i < j, image) whose surfaces are
closer than ``skin``: |x_j + image*L - x_i| < R_i + R_j + skin. ``image`` is the periodic image
of j relative to i for the positions *as given* (unwrapped positions are fine: the image is
computed from the raw coordinate difference). Pairs are sorted by (i, j).

The search is a cell list compiled with Numba (`_cell_pairs`): cubic-ish bins of side at
least the cut-off 2 R_max + skin, each grain compared with the grains of the 27 bins around
its own (fewer when an axis has only one or two bins). The number of bins is bounded by
about 2 N whatever the shape of the cell: an axis along which all grains lie within one
cut-off (a single layer of grains in a flat cell, L3 >> L1, L2) gets a single bin, and the
longest axes are coarsened until the bound holds, so no array of L3/cut-off empty bins is
ever allocated. Cells smaller than two cut-offs along an axis (several images of one grain
within reach) go to an O(N^2) search over all images (tiny test systems).
"""
from __future__ import annotations

import numba as nb
import numpy as np

#: below this many grains the cell list runs on one thread (else on numba's current count)
PARALLEL_MIN_GRAINS = 20000


def find_pairs(x: np.ndarray, radius: np.ndarray, lengths: np.ndarray, skin: float):
    """Return (i, j, image, distance) of all pairs with surface gap < skin (m).

    i < j (int64), image (P, 3) int64, distance |x_j + image*L - x_i| (m), sorted by (i, j).
    """
    x = np.ascontiguousarray(x, dtype=np.float64)
    radius = np.ascontiguousarray(radius, dtype=np.float64)
    lengths = np.asarray(lengths, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 3 or len(radius) != len(x):
        raise ValueError(f"positions must be (N, 3) with N radii, got {x.shape} and "
                         f"{radius.shape}")
    if len(x) < 2:
        e = np.zeros(0, np.int64)
        return e, e, np.zeros((0, 3), np.int64), np.zeros(0)
    cutoff = 2.0 * float(np.max(radius)) + float(skin)
    if np.any(cutoff * 2 > lengths):
        return _find_pairs_bruteforce(x, radius, lengths, skin)
    wrapped = x - np.floor(x / lengths) * lengths
    wrapped = np.where(wrapped >= lengths, wrapped - lengths, wrapped)
    nbin = cell_bins(wrapped, lengths, cutoff)
    threads = nb.get_num_threads()
    if len(x) < PARALLEL_MIN_GRAINS and threads > 1:
        # small systems: one thread (waking a pool costs more than the search)
        nb.set_num_threads(1)
    try:
        i, j, img, dist = _cell_pairs(x, wrapped, radius, lengths, float(skin), nbin)
    finally:
        nb.set_num_threads(threads)
    return i, j, img, dist


def cell_bins(wrapped: np.ndarray, lengths: np.ndarray, cutoff: float) -> np.ndarray:
    """Bins per axis of the cell list: floor(L/cut-off), 1 along an axis where all grains
    lie within one cut-off, the longest axes halved until there are at most 2 N + 27."""
    n = len(wrapped)
    nbin = np.maximum(1, np.floor(lengths / cutoff)).astype(np.int64)
    for a in range(3):
        if np.ptp(wrapped[:, a]) < cutoff:
            nbin[a] = 1
    while np.prod(nbin.astype(float)) > 2 * n + 27:
        a = int(np.argmax(nbin))
        nbin[a] = max(1, nbin[a] // 2)
    return nbin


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
def _scan(i, x, wrapped, radius, L, skin, nbin, ox, oy, oz, start, members, fill, out_j,
          out_img, out_d):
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


@nb.njit(cache=True, parallel=True)
def _cell_pairs(x, wrapped, radius, L, skin, nbin):
    N = x.shape[0]
    ncell = nbin[0] * nbin[1] * nbin[2]
    # bins: counting sort of the grains (members of bin c: members[start[c]:start[c+1]],
    # ascending)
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
    # count, then fill (each grain's pairs in its own slice), then sort each slice by j
    ox = _offsets(nbin[0])
    oy = _offsets(nbin[1])
    oz = _offsets(nbin[2])
    none_j = np.empty(0, np.int64)
    none_img = np.empty((0, 3), np.int64)
    none_d = np.empty(0)
    count = np.zeros(N + 1, np.int64)
    for i in nb.prange(N):
        count[i + 1] = _scan(i, x, wrapped, radius, L, skin, nbin, ox, oy, oz, start,
                             members, 0, none_j, none_img, none_d)
    for i in range(N):
        count[i + 1] += count[i]
    P = count[N]
    out_i = np.empty(P, np.int64)
    out_j = np.empty(P, np.int64)
    out_img = np.empty((P, 3), np.int64)
    out_d = np.empty(P)
    for i in nb.prange(N):
        c0 = count[i]
        _scan(i, x, wrapped, radius, L, skin, nbin, ox, oy, oz, start, members, c0, out_j,
              out_img, out_d)
        c1 = count[i + 1]
        for q in range(c0, c1):
            out_i[q] = i
        # insertion sort of the slice by j (a few pairs per grain)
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
    return out_i, out_j, out_img, out_d


def _find_pairs_bruteforce(x, radius, lengths, skin):
    """Small cells (cutoff > L/2): all images within reach, O(N^2). Used by tiny tests."""
    n = len(x)
    out_i, out_j, out_img, out_d = [], [], [], []
    cutoff = 2.0 * float(np.max(radius)) + float(skin)
    reach = np.ceil(cutoff / lengths).astype(int)
    shifts = np.array([(a, b, c) for a in range(-reach[0], reach[0] + 1)
                       for b in range(-reach[1], reach[1] + 1)
                       for c in range(-reach[2], reach[2] + 1)])
    iu, ju = np.triu_indices(n, k=1)
    d0 = x[ju] - x[iu]
    base = -np.rint(d0 / lengths).astype(np.int64)
    for s in shifts:
        img = base + s
        r = d0 + img * lengths
        dist = np.sqrt(np.einsum("ij,ij->i", r, r))
        keep = dist < radius[iu] + radius[ju] + skin
        out_i.append(iu[keep]); out_j.append(ju[keep]); out_img.append(img[keep])
        out_d.append(dist[keep])
    i = np.concatenate(out_i).astype(np.int64); j = np.concatenate(out_j).astype(np.int64)
    img = np.concatenate(out_img).reshape(-1, 3); d = np.concatenate(out_d)
    order = np.lexsort((img[:, 2], img[:, 1], img[:, 0], j, i))
    return i[order], j[order], img[order], d[order]


def spatial_order(x: np.ndarray, lengths: np.ndarray, cell: float) -> np.ndarray:
    """A permutation of the grains that keeps neighbours close in memory: the Morton
    (Z-order) key of the cubic cells of side about ``cell`` (m) holding the (wrapped)
    positions, ties kept in the given order. Cheap for any cell shape (only keys: no
    array over the cells, so a flat cell with L3 >> L1, L2 costs nothing more)."""
    x = np.asarray(x, dtype=np.float64)
    lengths = np.asarray(lengths, dtype=np.float64)
    if len(x) == 0:
        return np.zeros(0, np.int64)
    n = np.clip(np.floor(lengths / cell), 1, 2 ** 21 - 1).astype(np.int64)
    ci = np.floor((x / lengths - np.floor(x / lengths)) * n).astype(np.int64)
    ci = np.clip(ci, 0, n - 1)
    key = np.zeros(len(x), np.int64)
    for b in range(21):
        for a in range(3):
            key |= ((ci[:, a] >> b) & 1) << (3 * b + a)
    return np.argsort(key, kind="stable")

