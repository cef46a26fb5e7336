"""Rigidity matrix G of a contact network and its degrees of indeterminacy ([Roux-lectures-1]).

G maps U = (u~_i, theta_i, gamma) (layout :class:`probes.network.DofLayout`) to the relative
displacements at the contacts, the approach of i towards j ([Roux-lectures-1], periodic form):

    dU_ij = u~_i - u~_j + (R_i theta_i + R_j theta_j) x n_ij + eps . r_ij,

with eps the symmetric strain tensor (compression positive) given by its engineering Voigt
components gamma = (e11, e22, e33, 2e23, 2e13, 2e12). Rows are, per contact, the normal
component n.dU then (frictional networks) the tangential components t1.dU, t2.dU, with
t1 = F_T/|F_T| when the contact carries a tangential force ([Roux-lectures-1]'s basis) and any unit
tangent otherwise, t2 = n x t1. Frictionless: one row per contact, normal only.
H = G^T maps contact forces (force by i on j, same basis) to the external load
(forces, torques, V*sigma conjugate to gamma).

Degrees of indeterminacy: k = dim Ker G (mechanisms, global motions included),
h = dim Ker G^T (self-stresses), with N_f + h = m N_c + k (m = 3 frictional, 1 frictionless),
N_f the number of free DOFs (after pinning, if a pinning basis is applied).

Two dimensions (``net.dimension == 2``, disks in the plane z = 0): the same formula with
theta = theta_z e_z and eps in the plane; per contact the normal row and ONE tangential row,
t = e_z x n = (-n_y, n_x, 0), so that (R_i theta_i + R_j theta_j) e_z x n contributes
R theta_z to t.dU (m = 2 frictional, 1 frictionless); columns of
:class:`probes.network.DofLayout` with d = 2 (u_x, u_y, theta_z, gamma = (e11, e22, 2e12)).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .network import DofLayout, ProbeNetwork


def tangent_basis(net: ProbeNetwork) -> tuple[np.ndarray, np.ndarray]:
    """(t1, t2) per contact, orthonormal with n (3D)."""
    if net.dimension != 3:
        raise ValueError("tangent_basis: a 3D basis (t1, t2); use contact_directions in 2D")
    n = net.normal
    ftn = np.linalg.norm(net.ft, axis=1)
    use_f = ftn > 1e-12 * np.maximum(net.fn, 1e-300)
    k = np.argmin(np.abs(n), axis=1)
    e = np.zeros_like(n)
    e[np.arange(len(n)), k] = 1.0
    t1 = np.cross(n, e)
    t1 /= np.linalg.norm(t1, axis=1)[:, None]
    t1[use_f] = net.ft[use_f] / ftn[use_f, None]
    t2 = np.cross(n, t1)
    return t1, t2


def plane_tangent(normal: np.ndarray) -> np.ndarray:
    """t = e_z x n = (-n_y, n_x, 0) (2D contacts, (Nc, 3))."""
    t = np.zeros_like(normal)
    t[:, 0], t[:, 1] = -normal[:, 1], normal[:, 0]
    return t


def contact_directions(net: ProbeNetwork, frictional: bool | None = None) -> list:
    """The row directions of G per contact, each (Nc, 3): [n] frictionless; [n, t1, t2]
    (3D, :func:`tangent_basis`) or [n, e_z x n] (2D) frictional."""
    frictional = net.frictional if frictional is None else frictional
    if not frictional:
        return [net.normal]
    if net.dimension == 2:
        return [net.normal, plane_tangent(net.normal)]
    return [net.normal, *tangent_basis(net)]


def strain_coefficients(v: np.ndarray, r: np.ndarray, dimension: int = 3) -> np.ndarray:
    """d(v . eps . r)/d gamma for the engineering Voigt gamma of ``dimension``
    (:data:`probes.network.VOIGT`: (Nc, 6) in 3D, (Nc, 3) over (e11, e22, 2e12) in 2D):
    v_a r_a for a normal component, (v_a r_b + v_b r_a)/2 for a shear one."""
    from .network import VOIGT, check_dimension

    return np.stack(
        [
            v[:, a] * r[:, a] if a == b else 0.5 * (v[:, a] * r[:, b] + v[:, b] * r[:, a])
            for a, b in VOIGT[check_dimension(dimension)]
        ],
        axis=1,
    )


def _swapped_order(widths: list, total: int) -> np.ndarray:
    """The column order of a rigidity row with grains i and j swapped: the blocks of
    ``widths`` come in pairs (i's, j's: translations, then rotations), then the rest
    (the strains) unchanged."""
    edges = np.r_[0, np.cumsum(widths)]
    parts = []
    for p in range(0, len(widths), 2):
        parts += [np.arange(edges[p + 1], edges[p + 2]), np.arange(edges[p], edges[p + 1])]
    return np.concatenate(parts + [np.arange(edges[-1], total)])


def rigidity_matrix(
    net: ProbeNetwork, layout: DofLayout | None = None, backbone_only: bool = True
) -> sp.csr_matrix:
    """Sparse G (m*Nc x layout.size) of the (backbone) contacts of ``net``.

    Built row by row in CSR form (every row of one kind has the same number of entries:
    u~_i, u~_j [, theta_i, theta_j for the tangential rows] [, the strains]), without an
    intermediate COO matrix; the column indices of each row are sorted. 2D: module doc."""
    from .network import layout_of

    if layout is None:
        layout = layout_of(net)
    if layout.dimension != net.dimension:
        raise ValueError(
            f"rigidity_matrix: layout of dimension {layout.dimension} for a "
            f"network of dimension {net.dimension}"
        )
    sel = net.active if (backbone_only and net.active is not None) else np.ones(net.nc, bool)
    i, j = net.i[sel], net.j[sel]
    n, r = net.normal[sel], net.branch[sel]
    nc = len(i)
    dirs = [v[sel] for v in contact_directions(net, layout.rotations)]
    m = len(dirs)
    dt, ax = layout.n_trans, list(layout.rotation_axes)
    Ri, Rj = net.radius[i], net.radius[j]
    ns = layout.n_strain
    strain_cols = layout.strain0 + np.arange(ns) if layout.strain else np.zeros(0, np.int64)
    kinds = []  # per row kind q: its (nc, w) column and value pieces, its rotation columns
    for q, v in enumerate(dirs):
        cols = [layout.trans(i), layout.trans(j)]
        vals = [v[:, :dt], -v[:, :dt]]
        if layout.rotations and q > 0:
            # v.(theta x n) = theta.(n x v)
            nxv = np.cross(n, v)[:, ax]
            cols += [layout.rot(i), layout.rot(j)]
            vals += [Ri[:, None] * nxv, Rj[:, None] * nxv]
        if layout.strain:
            cols.append(np.broadcast_to(strain_cols, (nc, ns)))
            vals.append(strain_coefficients(v, r, layout.dimension))
        kinds.append((cols, vals, layout.rotations and q > 0))
    widths = [sum(c.shape[1] for c in cols) for cols, _, _ in kinds]
    # row m c + q is kind q of contact c: the kinds' entries side by side per contact,
    # flattened, give the rows in order; written in place into the CSR arrays (int32
    # indices where they fit, as scipy would convert them)
    itype = np.int32 if max(layout.size, nc * sum(widths)) < 2**31 else np.int64
    indices = np.empty((nc, sum(widths)), itype)
    data = np.empty((nc, sum(widths)))
    swap, same = np.flatnonzero(i > j), np.flatnonzero(i == j)
    off = 0
    for (cols, vals, rotates), w in zip(kinds, widths):
        C, V = indices[:, off : off + w], data[:, off : off + w]  # views
        p = 0
        for c, val in zip(cols, vals):
            C[:, p : p + c.shape[1]], V[:, p : p + c.shape[1]] = c, val
            p += c.shape[1]
        # sorted columns without sorting every row: translations < rotations < strains,
        # each block ascending, so a row is in order for i < j and in order with the blocks
        # of i and j swapped for i > j; i == j (a grain touching its own periodic image,
        # duplicate columns) is sorted
        o = _swapped_order([dt, dt] + ([len(ax)] * 2 if rotates else []), w)
        C[swap] = C[swap][:, o]
        V[swap] = V[swap][:, o]
        if len(same):
            o = np.argsort(C[same], axis=1, kind="stable")
            C[same] = np.take_along_axis(C[same], o, axis=1)
            V[same] = np.take_along_axis(V[same], o, axis=1)
        off += w
    del kinds
    indices, data = indices.reshape(-1), data.reshape(-1)
    indptr = np.concatenate([[0], np.cumsum(np.tile(widths, nc))]).astype(itype)
    G = sp.csr_matrix((data, indices, indptr), shape=(m * nc, layout.size))
    G.has_sorted_indices = True
    if np.any(i == j):  # a grain touching its own periodic image: u~_i - u~_i
        G.sum_duplicates()
    return G


def indeterminacy(
    G: sp.spmatrix | np.ndarray,
    basis: sp.spmatrix | np.ndarray | None = None,
    rtol: float = 1e-9,
    max_dense: int = 12000,
) -> dict:
    """Degrees k (mechanisms) and h (self-stresses) of G restricted to the columns of
    ``basis`` (G @ basis), by dense SVD with unit-normalised columns (column scaling
    changes neither kernel dimension). k and h are computed from separate SVDs of G and
    G^T and the identity N_f + h = m N_c + k is checked."""
    A = G @ basis if basis is not None else G
    A = sp.csr_matrix(A)
    nrow, ncol = A.shape
    if max(nrow, ncol) > max_dense:
        raise ValueError(f"indeterminacy: matrix {nrow}x{ncol} exceeds max_dense={max_dense}")
    D = A.toarray()
    cn = np.linalg.norm(D, axis=0)
    D = D[:, cn > 0] / cn[cn > 0]
    zero_cols = int(np.sum(cn == 0))

    def rank(M):
        if M.size == 0:
            return 0
        s = np.linalg.svd(M, compute_uv=False)
        return int(np.sum(s > rtol * s[0])) if s.size and s[0] > 0 else 0

    rank_g = rank(D)
    rank_h = rank(D.T.copy())
    k = ncol - rank_g
    h = nrow - rank_h
    return dict(
        n_free=ncol,
        n_rows=nrow,
        rank=rank_g,
        k=k,
        h=h,
        zero_columns=zero_cols,
        identity_holds=bool(ncol + h == nrow + k),
    )


def rotation_directions(net: ProbeNetwork) -> list:
    """The axes of the relative-rotation rows of the rolling and twisting springs per
    contact, each (Nc, 3): [t1, t2, n] in 3D (two rolling axes, the twisting axis), [e_z]
    in 2D (rolling only: a disk cannot twist)."""
    if net.dimension == 2:
        ez = np.zeros_like(net.normal)
        ez[:, 2] = 1.0
        return [ez]
    return [*tangent_basis(net), net.normal]


def rotation_rows(
    net: ProbeNetwork, layout: DofLayout | None = None, backbone_only: bool = True
) -> sp.csr_matrix:
    """Sparse G_rot (m_r Nc x layout.size): the relative rotations (theta_i - theta_j).a of
    the (backbone) contacts along the axes of :func:`rotation_directions` (m_r = 3, or 1 in
    2D), the conjugate of the rolling and twisting moments (M_i = -M_j). Zero rows when the
    layout has no rotations."""
    from .network import layout_of

    if layout is None:
        layout = layout_of(net)
    sel = net.active if (backbone_only and net.active is not None) else np.ones(net.nc, bool)
    i, j = net.i[sel], net.j[sel]
    dirs = [v[sel] for v in rotation_directions(net)]
    nc, m = len(i), len(dirs)
    if not layout.rotations:
        return sp.csr_matrix((m * nc, layout.size))
    ax = list(layout.rotation_axes)
    rows, cols, vals = [], [], []
    for q, a in enumerate(dirs):
        row = m * np.arange(nc) + q
        for g, sign in ((i, 1.0), (j, -1.0)):
            rows.append(np.repeat(row, len(ax)))
            cols.append(layout.rot(g).ravel())
            vals.append((sign * a[:, ax]).ravel())
    G = sp.csr_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
        shape=(m * nc, layout.size),
    )
    G.sum_duplicates()
    return G
