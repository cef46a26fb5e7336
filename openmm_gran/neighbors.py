"""Candidate contact pairs in an orthorhombic periodic cell (SciPy periodic k-d tree).

``find_pairs(x, radius, lengths, skin)`` returns every pair (i < j, image) whose surfaces are
closer than ``skin``: |x_j + image*L - x_i| < R_i + R_j + skin. ``image`` is the periodic image
of j relative to i for the positions *as given* (unwrapped positions are fine: the image is
computed from the raw coordinate difference). Pairs are sorted by (i, j).
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def find_pairs(x: np.ndarray, radius: np.ndarray, lengths: np.ndarray, skin: float):
    """Return (i, j, image, distance) of all pairs with surface gap < skin (m)."""
    x = np.asarray(x, dtype=np.float64)
    lengths = np.asarray(lengths, dtype=np.float64)
    n = len(x)
    wrapped = x - np.floor(x / lengths) * lengths
    # cKDTree wants coordinates in [0, L): guard against rounding to exactly L
    wrapped = np.where(wrapped >= lengths, wrapped - lengths, wrapped)
    cutoff = 2.0 * float(np.max(radius)) + float(skin)
    if np.any(cutoff * 2 > lengths):
        return _find_pairs_bruteforce(x, radius, lengths, skin)
    tree = cKDTree(wrapped, boxsize=lengths)
    pairs = tree.query_pairs(cutoff, output_type="ndarray")
    if len(pairs) == 0:
        e = np.zeros(0, np.int64)
        return e, e, np.zeros((0, 3), np.int64), np.zeros(0)
    i = np.minimum(pairs[:, 0], pairs[:, 1]).astype(np.int64)
    j = np.maximum(pairs[:, 0], pairs[:, 1]).astype(np.int64)
    d = x[j] - x[i]
    image = -np.rint(d / lengths).astype(np.int64)
    r = d + image * lengths
    dist = np.sqrt(np.einsum("ij,ij->i", r, r))
    keep = dist < radius[i] + radius[j] + skin
    order = np.lexsort((j[keep], i[keep]))
    del n
    return i[keep][order], j[keep][order], image[keep][order], dist[keep][order]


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

