"""Contact stiffness, structural stiffness K(1) = G^T Kc G and geometric stiffness K(2)
([Roux-lectures-1], "Local stiffness matrices and structural stiffness matrix", "The geometric
stiffness matrix in the case of spheres").

All matrices use the full DOF layout of :class:`probes.network.DofLayout`; restrict them to
the free (pinned) DOFs with ``P.T @ K @ P`` (:func:`restrict`). Every function holds in 2D
(disks, rows (n, t = e_z x n) per contact, :mod:`probes.rigidity`) with the same formulas.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .network import DofLayout, ProbeNetwork, layout_of
from .rigidity import contact_directions, rigidity_matrix, strain_coefficients


def sliding_contacts(net: ProbeNetwork) -> np.ndarray:
    """Contacts at the Coulomb limit, as the contact law decides
    (:meth:`openmm_gran.contact.ContactLaw.sliding`, carried by the network)."""
    return net.sliding


def rows_per_contact(net: ProbeNetwork) -> int:
    """Rows of G per contact: 1 frictionless, d frictional (n, then d - 1 tangents)."""
    return net.dimension if net.frictional else 1


def slip_sign(net: ProbeNetwork, backbone_only: bool = True) -> np.ndarray:
    """s = sign(F_T . t1) per contact (+1 where F_T = 0): t1 is F_T/|F_T| in 3D, so s = +1
    there; in 2D t = e_z x n is fixed and F_T = s |F_T| t."""
    sel = net.active if (backbone_only and net.active is not None) else np.ones(net.nc, bool)
    if not net.frictional or net.dimension == 3:
        return np.ones(int(sel.sum()))
    t1 = contact_directions(net)[1][sel]
    return np.where(np.einsum("ca,ca->c", net.ft[sel], t1) < 0, -1.0, 1.0)


def plastic_contacts(net: ProbeNetwork, dU: np.ndarray, backbone_only: bool = True) -> np.ndarray:
    """Contacts (of the backbone, in G's row order) at the Coulomb limit that the relative
    displacement increment dU (rows (n, t1[, t2]) per contact) loads plastically:
    s K_T dU_t1 - mu K_N dU_n > 0, i.e. |F_T| would grow faster than mu F_N, with
    s = :func:`slip_sign` ([Roux-lectures-1]; s = 1 in 3D where t1 = F_T/|F_T|)."""
    sel = net.active if (backbone_only and net.active is not None) else np.ones(net.nc, bool)
    if not net.frictional:
        return np.zeros(int(sel.sum()), bool)
    kn, kt = net.kn[sel], net.kt[sel]
    d = np.asarray(dU).reshape(len(kn), rows_per_contact(net))
    s = slip_sign(net, backbone_only)
    return sliding_contacts(net)[sel] & (s * kt * d[:, 1] - net.friction * kn * d[:, 0] > 0)


def contact_stiffness(
    net: ProbeNetwork, backbone_only: bool = True, dU: np.ndarray | None = None
) -> sp.spmatrix:
    """Contact stiffness matrix Kc in the row basis of G ((n, t1, t2) per contact in 3D,
    (n, t) in 2D, or n frictionless).

    Elastic form diag(K_N, K_T[, K_T]) ([Roux-lectures-1], used for moduli). With ``dU``
    (relative displacements in the same row basis) the elastoplastic form of
    [Roux-lectures-1] is used for contacts at the Coulomb limit that ``dU`` loads
    plastically (:func:`plastic_contacts`): the t1-row becomes (s mu K_N, 0[, 0]), not
    symmetric (d|F_T| = mu K_N dU_n, s = :func:`slip_sign`), and that contact's t1-row no
    longer resists tangential motion.
    """
    sel = net.active if (backbone_only and net.active is not None) else np.ones(net.nc, bool)
    kn, kt = net.kn[sel], net.kt[sel]
    if not net.frictional:
        return sp.diags(kn)
    nc = len(kn)
    m = rows_per_contact(net)
    rows = np.arange(m * nc)
    cols = np.arange(m * nc)
    vals = np.stack([kn] + [kt] * (m - 1), axis=1).ravel()
    if dU is not None:
        pc = np.flatnonzero(plastic_contacts(net, dU, backbone_only))
        vals = vals.copy()
        vals[m * pc + 1] = 0.0
        rows = np.concatenate([rows, m * pc + 1])
        cols = np.concatenate([cols, m * pc])
        vals = np.concatenate([vals, slip_sign(net, backbone_only)[pc] * net.friction * kn[pc]])
    return sp.csr_matrix((vals, (rows, cols)), shape=(m * nc, m * nc))


def structural_stiffness(
    net: ProbeNetwork, layout: DofLayout | None = None, G: sp.csr_matrix | None = None
) -> sp.csr_matrix:
    """K(1) = G^T Kc G with the elastic contact stiffness (sparse, symmetric), plus
    :func:`rotational_stiffness` (the rolling and twisting springs) when the law has them."""
    if G is None:
        G = rigidity_matrix(net, layout)
    Kc = contact_stiffness(net)
    K = sp.csr_matrix(G.T @ (Kc @ G))
    if net.law is not None and net.law.rolls:  # the rolling and twisting springs
        K = K + rotational_stiffness(net, layout if layout is not None else layout_of(net))
    return sp.csr_matrix(K)


def geometric_stiffness(net: ProbeNetwork, layout: DofLayout | None = None) -> sp.csr_matrix:
    """Geometric stiffness K(2) of spheres ([Roux-lectures-1]); disks in 2D.

    Normal forces: F_N n follows the rotation of n, dn = (1/r)(1 - nn) dr with the change of
    branch vector dr = -D U, D U = u~_i - u~_j + eps.r (the centre-to-centre part of the
    relative displacement). This gives the symmetric, negative semi-definite
    K(2)_N = -sum_c (F_N/r) D^T (1 - nn) D, which is the geometric part of the Hessian of the
    Hertz energy with respect to U (strain DOFs included): K(1) + K(2) is that Hessian for
    frictionless contacts.
    Tangential forces: dF_T = +[F_T.(du_i - du_j)] n/r
    + 1/2 [(dtheta_i + dtheta_j).n] (n x F_T), transmitted to the grains by G^T (not
    symmetric). The sign of the first term keeps F_T normal to n (dF_T.n = -F_T.dn, with
    dn = (1 - nn)(du_j - du_i)/r); the slide of 000 prints it with the opposite sign. The change of
    the torque arms R_i n under rotation of n is not included. In 2D D has the in-plane components
    only (1 - nn is then the 2x2 projector t t) and the spin term vanishes (theta = theta_z e_z is
    normal to n).
    """
    if layout is None:
        layout = layout_of(net)
    d = layout.n_trans
    sel = net.active if net.active is not None else np.ones(net.nc, bool)
    i, j = net.i[sel], net.j[sel]
    n, r = net.normal[sel][:, :d], net.branch[sel]
    rn = np.linalg.norm(r, axis=1)
    fn, ft = net.fn[sel], net.ft[sel]
    nc = len(i)
    ns = layout.n_strain
    # D: (d Nc x size), D U = u~_i - u~_j + eps r (vector, in-plane in 2D), rows d c + a
    rows, cols, vals = [], [], []
    eye = np.eye(3)
    for a in range(d):
        row = d * np.arange(nc) + a
        rows += [row, row]
        cols += [layout.trans(i)[:, a], layout.trans(j)[:, a]]
        vals += [np.ones(nc), -np.ones(nc)]
        if layout.strain:
            rows.append(np.repeat(row, ns))
            cols.append(np.tile(layout.strain0 + np.arange(ns), nc))
            vals.append(strain_coefficients(np.tile(eye[a], (nc, 1)), r, d).ravel())
    D = sp.csr_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
        shape=(d * nc, layout.size),
    )
    proj = (np.eye(d)[None] - n[:, :, None] * n[:, None, :]) * (fn / rn)[:, None, None]
    Pb = sp.block_diag(list(proj), format="csr") if nc else sp.csr_matrix((0, 0))
    K2 = -(D.T @ Pb @ D)
    if layout.rotations and np.any(ft):
        ft = ft[:, :d]
        # dF_T (vector, d Nc) = A U; then contact-basis components and G^T
        # F_T stays normal to n: dF_T.n = -F_T.dn = -F_T.dr/r = +(F_T . DU)/r (dr = -DU)
        M1 = (n[:, :, None] * ft[:, None, :]) / rn[:, None, None]  # +(F_T . DU) n / r
        A = sp.block_diag(list(M1), format="csr") @ D
        if d == 3:
            nxf = np.cross(n, ft)
            rows, cols, vals = [], [], []
            for a in range(3):
                row = 3 * np.arange(nc) + a
                for g in (i, j):
                    rows.append(np.repeat(row, 3))
                    cols.append(layout.rot(g).ravel())
                    vals.append((0.5 * nxf[:, a][:, None] * n).ravel())
            A = A + sp.csr_matrix(
                (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                shape=(3 * nc, layout.size),
            )
        # to the contact basis (n, t1[, t2]) used by G
        Bm = np.stack([v[sel][:, :d] for v in contact_directions(net)], axis=1)
        Q = sp.block_diag(list(Bm), format="csr")
        G = rigidity_matrix(net, layout)
        K2 = K2 + G.T @ (Q @ A)
    return sp.csr_matrix(K2)


def restrict(K: sp.spmatrix, P: sp.spmatrix) -> sp.csr_matrix:
    """P^T K P (free DOFs)."""
    return sp.csr_matrix(P.T @ K @ P)


def rotational_springs(net: ProbeNetwork, backbone_only: bool = True) -> np.ndarray:
    """Stiffnesses (N m/rad) of the rows of :func:`probes.rigidity.rotation_rows`, per
    contact (Nc, 3) = (K_R, K_R, K_twist) in 3D, (Nc, 1) = K_R in 2D; zeros without rolling
    and twisting resistance. K_R = k_roll R*^2 (moment R* n x F_r of the force -k_roll u_r,
    u_r = R* (theta_i - theta_j) x n; R* = R_i R_j/(R_i + R_j)); K_twist the twisting
    sub-model's ``stiffness`` formula: k_twist (sds) or k_tang a^2/2 (marshall,
    a = sqrt(h R*), k_tang = K_T/a for mindlin, K_T for linear:
    openmm_gran/contact/twisting.py, :meth:`ProbeNetwork.twisting_constants`)."""
    sel = net.active if (backbone_only and net.active is not None) else np.ones(net.nc, bool)
    law = net.law
    m = 1 if net.dimension == 2 else 3
    out = np.zeros((int(sel.sum()), m))
    if law is None or not law.rolls:
        return out
    ri, rj = net.radius[net.i[sel]], net.radius[net.j[sel]]
    rstar = ri * rj / (ri + rj)
    model = law.model
    if law.rolling.active:
        out[:, : min(m, 2)] = (model.rolling_stiffness * rstar**2)[:, None]
    if law.twisting.active and m == 3:
        out[:, 2] = net.twisting_constants()[0][sel]
    return out


def rotational_stiffness(
    net: ProbeNetwork,
    layout: DofLayout | None = None,
    dU: np.ndarray | None = None,
    dR: np.ndarray | None = None,
) -> sp.csr_matrix:
    """G_rot^T diag(K_R, K_R, K_twist) G_rot: the rolling and twisting springs in the DOFs
    of the layout (zero without them or without rotations).

    With ``dU`` and ``dR`` (the relative displacements in the rows of G and the relative
    rotations in the rows of G_rot, as :func:`contact_stiffness` takes ``dU``) the
    elastoplastic form for the contacts at a cap that they load
    (:func:`rotational_contact_stiffness`): G_rot^T Krr G_rot + G_rot^T Krn G."""
    from .rigidity import rotation_rows

    if layout is None:
        layout = layout_of(net)
    if dU is not None and layout.rotations and net.law is not None and net.law.rolls:
        Krr, Krn = rotational_contact_stiffness(net, dU, dR)
        Gr = rotation_rows(net, layout)
        G = rigidity_matrix(net, layout)
        return sp.csr_matrix(Gr.T @ (Krr @ Gr) + Gr.T @ (Krn @ G))
    k = rotational_springs(net).ravel()
    if not np.any(k) or not layout.rotations:
        return sp.csr_matrix((layout.size, layout.size))
    Gr = rotation_rows(net, layout)
    return sp.csr_matrix(Gr.T @ (sp.diags(k) @ Gr))


def rolling_capped_contacts(net: ProbeNetwork) -> np.ndarray:
    """Contacts at the rolling cap, as the contact law decides from the history
    (:meth:`openmm_gran.contact.ContactLaw.rolling_capped`, carried by the network)."""
    return net.rolling_capped


def twisting_capped_contacts(net: ProbeNetwork) -> np.ndarray:
    """Contacts at the twisting cap (:meth:`openmm_gran.contact.ContactLaw.twisting_capped`)."""
    return net.twisting_capped


def cap_rates(net: ProbeNetwork, backbone_only: bool = True) -> dict:
    """Per contact (of the backbone): ``direction`` (Nc, 3) the unit rolling moment by i on
    j (0 where none), ``rolling_slope`` d|M_roll,cap|/dh = mu_roll R* K_N (N m/m),
    ``twist_sign`` s_t = sign(M_t) (+1 where 0), ``twisting_slope``
    d(mu_t F_crit)/dh = mu_t K_N + F_crit d mu_t/dh (N m/m): how the caps mu_roll R* F_crit
    and mu_t F_crit grow with the overlap h (dF_crit/dh = K_N: the bridge force at contact
    is constant)."""
    from openmm_gran.contact.rolling import rolling_cap_coefficient

    sel = net.active if (backbone_only and net.active is not None) else np.ones(net.nc, bool)
    M = net.rolling_moment[sel]
    mm = np.linalg.norm(M, axis=1)
    out = dict(direction=M / np.where(mm > 0, mm, 1.0)[:, None])
    kn, rstar = net.kn[sel], net.rstar[sel]
    out["rolling_slope"] = rolling_cap_coefficient(net.law.model, rstar) * rstar * kn
    mt = net.twisting_moment[sel]
    out["twist_sign"] = np.where(mt < 0, -1.0, 1.0)
    if net.law.twisting.active and net.dimension == 3:
        _, _, mu_t, slope = (v[sel] for v in net.twisting_constants())
        out["twisting_slope"] = mu_t * kn + net.critical_force[sel] * slope
    else:
        out["twisting_slope"] = np.zeros(len(kn))
    return out


def _moment_axis_components(net: ProbeNetwork, direction: np.ndarray, sel) -> np.ndarray:
    """(Nc, n_roll) components of the rolling moment direction on the rolling rows of
    G_rot (t1, t2 in 3D, e_z in 2D)."""
    from .rigidity import rotation_directions

    axes = rotation_directions(net)[: (1 if net.dimension == 2 else 2)]
    return np.stack([np.einsum("ca,ca->c", direction, a[sel]) for a in axes], axis=1)


def plastic_rotations(
    net: ProbeNetwork, dU: np.ndarray, dR: np.ndarray, backbone_only: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """(rolling, twisting): contacts (of the backbone) at the rolling / twisting cap that the
    relative displacements dU (rows of G) and rotations dR (rows of G_rot) load
    plastically, as :func:`plastic_contacts` for the Coulomb limit: K_R m.dR_roll -
    d|M_cap|/dh dU_n > 0 (the moment would outgrow its cap along its direction m) and
    s_t K_twist dR_twist - d(mu_t F_crit)/dh dU_n > 0 (:func:`cap_rates`)."""
    sel = net.active if (backbone_only and net.active is not None) else np.ones(net.nc, bool)
    nb = int(sel.sum())
    none = np.zeros(nb, bool)
    if not net.frictional or net.law is None or not net.law.rolls:
        return none, none.copy()
    dn = np.asarray(dU).reshape(nb, rows_per_contact(net))[:, 0]
    k = rotational_springs(net, backbone_only)
    r = np.asarray(dR).reshape(nb, k.shape[1])
    rate = cap_rates(net, backbone_only)
    roll = none.copy()
    if net.law.rolling.active:
        c = _moment_axis_components(net, rate["direction"], sel)
        dm = np.einsum("cq,cq->c", c, r[:, : c.shape[1]])
        roll = net.rolling_capped[sel] & (k[:, 0] * dm - rate["rolling_slope"] * dn > 0)
    twist = none.copy()
    if net.law.twisting.active and net.dimension == 3:
        crit = rate["twist_sign"] * k[:, 2] * r[:, 2] - rate["twisting_slope"] * dn
        twist = net.twisting_capped[sel] & (crit > 0)
    return roll, twist


def rotational_contact_stiffness(
    net: ProbeNetwork, dU: np.ndarray, dR: np.ndarray, backbone_only: bool = True
) -> tuple[sp.csr_matrix, sp.csr_matrix]:
    """(Krr, Krn): the elastoplastic stiffness of the rolling and twisting rows, Krr on the
    rows of G_rot (m_r Nc square) and Krn from the rows of G (m_r Nc x m Nc), so that the
    moments by i on j change by Krr dR + Krn dU. Elastic diag(K_R, K_R, K_twist)
    (:func:`rotational_springs`); for the contacts that dU, dR load at a cap
    (:func:`plastic_rotations`) the capped spring is removed along the current moment and
    the moment follows its cap instead, as the t1-row (s mu K_N, 0) of
    :func:`contact_stiffness`: rolling K_R (1 - m m) on (t1, t2) and m d|M_cap|/dh on dU_n;
    twisting 0 and s_t d(mu_t F_crit)/dh on dU_n (:func:`cap_rates`). Not symmetric."""
    sel = net.active if (backbone_only and net.active is not None) else np.ones(net.nc, bool)
    k = rotational_springs(net, backbone_only)
    nb, mr = k.shape
    m = rows_per_contact(net)
    roll, twist = plastic_rotations(net, dU, dR, backbone_only)
    rate = cap_rates(net, backbone_only)
    rr = [np.arange(mr * nb)]  # Krr: the springs, then the plastic corrections (summed)
    rc, rv = [rr[0]], [k.ravel()]
    nr, nc_, nv = [], [], []  # Krn
    q = np.flatnonzero(roll)
    if len(q):
        c = _moment_axis_components(net, rate["direction"], sel)[q]  # (nq, n_roll)
        w = c.shape[1]
        rows = mr * q[:, None] + np.arange(w)  # the rolling rows of the plastic contacts
        rr.append(np.repeat(rows, w, axis=1).ravel())
        rc.append(np.tile(rows, (1, w)).ravel())
        rv.append((-k[q, 0][:, None, None] * c[:, :, None] * c[:, None, :]).ravel())
        nr.append(rows.ravel())
        nc_.append(np.repeat(m * q, w))
        nv.append((c * rate["rolling_slope"][q][:, None]).ravel())
    q = np.flatnonzero(twist)
    if len(q):
        rr.append(mr * q + 2)
        rc.append(mr * q + 2)
        rv.append(-k[q, 2])
        nr.append(mr * q + 2)
        nc_.append(m * q)
        nv.append(rate["twist_sign"][q] * rate["twisting_slope"][q])

    def csr(r, c, v, shape):
        if not r:
            return sp.csr_matrix(shape)
        return sp.csr_matrix((np.concatenate(v), (np.concatenate(r), np.concatenate(c))), shape)

    Krr = csr(rr, rc, rv, (mr * nb, mr * nb))
    return Krr, csr(nr, nc_, nv, (mr * nb, m * nb))
