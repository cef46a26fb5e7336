"""Contact stiffness, structural stiffness K(1) = G^T Kc G and geometric stiffness K(2)
([Roux-lectures-1], "Local stiffness matrices and structural stiffness matrix", "The geometric
stiffness matrix in the case of spheres").

All matrices use the full DOF layout of :class:`probes.network.DofLayout`; restrict them to
the free (pinned) DOFs with ``P.T @ K @ P`` (:func:`restrict`).
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .network import ContactNetwork, DofLayout
from .rigidity import rigidity_matrix, strain_coefficients, tangent_basis


def sliding_contacts(net: ContactNetwork) -> np.ndarray:
    """Contacts at the Coulomb limit, as the contact law decides
    (:meth:`openmm_gran.models.ContactLaw.sliding`, carried by the network)."""
    return net.sliding


def plastic_contacts(net: ContactNetwork, dU, backbone_only: bool = True) -> np.ndarray:
    """Contacts (of the backbone, in G's row order) at the Coulomb limit that the relative
    displacement increment dU (rows (n, t1, t2) per contact) loads plastically:
    K_T dU_t1 - mu K_N dU_n > 0 with t1 = F_T/|F_T| ([Roux-lectures-1])."""
    sel = net.active if (backbone_only and net.active is not None) else np.ones(net.nc, bool)
    if not net.frictional:
        return np.zeros(int(sel.sum()), bool)
    kn, kt = net.kn[sel], net.kt[sel]
    d = np.asarray(dU).reshape(len(kn), 3)
    return sliding_contacts(net)[sel] & (kt * d[:, 1] - net.friction * kn * d[:, 0] > 0)


def contact_stiffness(net: ContactNetwork, backbone_only: bool = True,
                      dU: np.ndarray | None = None) -> sp.spmatrix:
    """Contact stiffness matrix Kc in the row basis of G ((n, t1, t2) per contact, or n).

    Elastic form diag(K_N, K_T, K_T) ([Roux-lectures-1], used for moduli). With ``dU`` (relative
    displacements in the same row basis) the elastoplastic form of [Roux-lectures-1] is used for contacts
    at the Coulomb limit when K_T dU_t - mu K_N dU_n > 0 (t = t1 = F_T/|F_T|): the t-row
    becomes (mu K_N, 0, 0), not symmetric, and that contact's t-row no longer resists
    tangential motion.
    """
    sel = net.active if (backbone_only and net.active is not None) else np.ones(net.nc, bool)
    kn, kt = net.kn[sel], net.kt[sel]
    if not net.frictional:
        return sp.diags(kn)
    nc = len(kn)
    rows = np.arange(3 * nc)
    cols = np.arange(3 * nc)
    vals = np.stack([kn, kt, kt], axis=1).ravel()
    if dU is not None:
        pc = np.flatnonzero(plastic_contacts(net, dU, backbone_only))
        vals = vals.copy()
        vals[3 * pc + 1] = 0.0
        rows = np.concatenate([rows, 3 * pc + 1])
        cols = np.concatenate([cols, 3 * pc])
        vals = np.concatenate([vals, net.friction * kn[pc]])
    return sp.csr_matrix((vals, (rows, cols)), shape=(3 * nc, 3 * nc))


def structural_stiffness(net: ContactNetwork, layout: DofLayout | None = None,
                         G=None) -> sp.csr_matrix:
    """K(1) = G^T Kc G with the elastic contact stiffness (sparse, symmetric)."""
    if G is None:
        G = rigidity_matrix(net, layout)
    Kc = contact_stiffness(net)
    return sp.csr_matrix(G.T @ (Kc @ G))


def geometric_stiffness(net: ContactNetwork, layout: DofLayout | None = None) -> sp.csr_matrix:
    """Geometric stiffness K(2) of spheres ([Roux-lectures-1]).

    Normal forces: F_N n follows the rotation of n, dn = (1/r)(1 - nn) dr with the change of
    branch vector dr = -D U, D U = u~_i - u~_j + eps.r (the centre-to-centre part of the
    relative displacement). This gives the symmetric, negative semi-definite
    K(2)_N = -sum_c (F_N/r) D^T (1 - nn) D, which is the geometric part of the Hessian of the
    Hertz energy with respect to U (strain DOFs included): K(1) + K(2) is that Hessian for
    frictionless contacts.
    Tangential forces: dF_T = +[F_T.(du_i - du_j)] n/r
    + 1/2 [(dtheta_i + dtheta_j).n] (n x F_T), transmitted to the grains by G^T (not
    symmetric). The sign of the first term keeps F_T normal to n (dF_T.n = -F_T.dn, with
    dn = (1 - nn)(du_j - du_i)/r); the slide of 000 prints it with the opposite sign. The change of the torque arms R_i n under rotation of n is not included.
    """
    if layout is None:
        layout = DofLayout(net.n, rotations=net.frictional, strain=True)
    sel = net.active if net.active is not None else np.ones(net.nc, bool)
    i, j = net.i[sel], net.j[sel]
    n, r = net.normal[sel], net.branch[sel]
    rn = np.linalg.norm(r, axis=1)
    fn, ft = net.fn[sel], net.ft[sel]
    nc = len(i)
    # D: (3 Nc x size), D U = u~_i - u~_j + eps r (vector), rows 3c+a
    rows, cols, vals = [], [], []
    eye = np.eye(3)
    for a in range(3):
        row = 3 * np.arange(nc) + a
        rows += [row, row]
        cols += [layout.trans(i)[:, a], layout.trans(j)[:, a]]
        vals += [np.ones(nc), -np.ones(nc)]
        if layout.strain:
            rows.append(np.repeat(row, 6))
            cols.append(np.tile(layout.strain0 + np.arange(6), nc))
            vals.append(strain_coefficients(np.tile(eye[a], (nc, 1)), r).ravel())
    D = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(3 * nc, layout.size))
    proj = (eye[None] - n[:, :, None] * n[:, None, :]) * (fn / rn)[:, None, None]
    Pb = sp.block_diag(list(proj), format="csr") if nc else sp.csr_matrix((0, 0))
    K2 = -(D.T @ Pb @ D)
    if layout.rotations and np.any(ft):
        # dF_T (vector, 3 Nc) = A U; then contact-basis components and G^T
        t1, t2 = tangent_basis(net)
        t1, t2 = t1[sel], t2[sel]
        # F_T stays normal to n: dF_T.n = -F_T.dn = -F_T.dr/r = +(F_T . DU)/r (dr = -DU)
        M1 = (n[:, :, None] * ft[:, None, :]) / rn[:, None, None]   # +(F_T . DU) n / r
        A = sp.block_diag(list(M1), format="csr") @ D
        nxf = np.cross(n, ft)
        rows, cols, vals = [], [], []
        for a in range(3):
            row = 3 * np.arange(nc) + a
            for g in (i, j):
                rows.append(np.repeat(row, 3))
                cols.append(layout.rot(g).ravel())
                vals.append((0.5 * nxf[:, a][:, None] * n).ravel())
        A = A + sp.csr_matrix((np.concatenate(vals),
                               (np.concatenate(rows), np.concatenate(cols))),
                              shape=(3 * nc, layout.size))
        # to the contact basis (n, t1, t2) used by G
        Bm = np.stack([n, t1, t2], axis=1)        # (nc, 3, 3): rows are basis vectors
        Q = sp.block_diag(list(Bm), format="csr")
        G = rigidity_matrix(net, layout)
        K2 = K2 + G.T @ (Q @ A)
    return sp.csr_matrix(K2)


def restrict(K, P):
    """P^T K P (free DOFs)."""
    return sp.csr_matrix(P.T @ K @ P)
