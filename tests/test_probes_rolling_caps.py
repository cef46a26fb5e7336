"""The rolling and twisting caps in the probes (issue 21, item 2): the network reads the
rolling and twisting history of a state as the engine keeps it, the contact law decides
which contacts sit at a cap, and a capped contact that a displacement loads loses its
spring along the moment, which then follows its cap (as the t1-row (s mu K_N, 0) of a
contact at the Coulomb limit), while unloading keeps the elastic spring.

(a) a grain between two fixed ones with a rolling (then a twisting) spring at its cap: the
6x6 block of K(1) written in the test from the formulas (and the 3x3 block of a disk);
(b) the history of a state written and read back is the engine's, bit for bit; (c) the
elastoplastic moduli of a packing under way in a compression, hundreds of contacts at their
caps, against the engine's stress response to 1e-7 more of the same compression (Numba);
(d) without a contact at a cap the moduli are those of the network without history, bit
for bit, and the marshall twisting constants those of the hard-coded formulas they replace.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from helpers import R, data_file

from openmm_gran.state.state import ContactModel, Contacts, Materials, State
from probes.network import contact_network, from_contacts, layout_of
from probes.rigidity import rigidity_matrix, rotation_rows
from probes.stiffness import contact_stiffness, plastic_rotations, rotational_stiffness

E, NU = 70e9, 0.3
H0 = 1e-6  # overlap (m)
RSTAR = R / 2
K_ROLL, MU_ROLL, K_TW, MU_TW = 4e5, 0.05, 0.5, 1e-6
ROLLING = dict(
    friction=0.3,
    damping_ratio=0.0,
    rolling="sds",
    rolling_stiffness=K_ROLL,
    rolling_friction=MU_ROLL,
    twisting="sds",
    twisting_stiffness=K_TW,
    twisting_friction=MU_TW,
)
#: the packing of (b) and (c): dense_500 with rolling and twisting caps small enough that a
#: compression of 1e-5 takes hundreds of contacts to them
PACKING = dict(
    rolling="sds",
    rolling_stiffness=1e6,
    rolling_friction=0.02,
    twisting="sds",
    twisting_stiffness=0.05,
    twisting_friction=2e-6,
)


def three_grains(ur=None, tw=None) -> State:
    """Grain 1 between the fixed grains 0 and 2 on the x axis (contacts (0, 1), (1, 2),
    n = e_x), with the rolling displacements ``ur`` (2, 3) and twist angles ``tw`` (2,) of
    the two contacts as their history."""
    c = 10 * R
    x = np.array([[c - 2 * R + H0, c, c], [c, c, c], [c + 2 * R - H0, c, c]])
    s = State(
        radius=np.full(3, R),
        position=x,
        cell=np.diag([20 * R] * 3),
        materials=Materials(np.array([E]), np.array([NU]), np.array([2500.0])),
        fixed=np.array([True, False, True]),
        contact_model=ContactModel(**ROLLING),
        contacts=Contacts(np.array([[0, 1], [1, 2]]), np.zeros((2, 3), np.int64), np.zeros((2, 3))),
    )
    s.extras["contacts/rolling_displacement"] = np.zeros((2, 3)) if ur is None else ur
    s.extras["contacts/twist_angle"] = np.zeros(2) if tw is None else tw
    return s


def grain_block(net, theta):
    """The (u_1, theta_1) block of G^T Kc G + the rotational stiffness, elastoplastic for
    the rotation ``theta`` of grain 1 (rad), and the plastic (rolling, twisting) masks."""
    lay = layout_of(net)
    U = np.zeros(lay.size)
    U[lay.rot(1)] = theta
    G, Gr = rigidity_matrix(net, lay), rotation_rows(net, lay)
    dU, dR = G @ U, Gr @ U
    K = G.T @ contact_stiffness(net, dU=dU) @ G + rotational_stiffness(net, lay, dU=dU, dR=dR)
    dofs = np.concatenate([lay.trans(1), lay.rot(1)])
    return K.toarray()[np.ix_(dofs, dofs)], plastic_rotations(net, dU, dR)


def elastic_block(KN, KT, k_roll_r, k_tw):
    """By hand: translations diag(2K_N, 2K_T, 2K_T), rotations 2 k_twist e_x e_x +
    (2 K_T R^2 + 2 K_R)(e_y e_y + e_z e_z) (the couplings of the two contacts cancel)."""
    B = np.zeros((6, 6))
    B[0, 0], B[1, 1], B[2, 2] = 2 * KN, 2 * KT, 2 * KT
    B[3, 3] = 2 * k_tw
    B[4, 4] = B[5, 5] = 2 * KT * R**2 + 2 * k_roll_r
    return B


def test_rolling_spring_at_its_cap_by_hand():
    """Contact A = (0, 1) with u_r = -(mu_roll F_N / k_roll)(cos p e_y + sin p e_z): its
    moment by 0 on 1, -k_roll R* n x u_r = mu_roll R* F_N m with m = (0, -sin p, cos p),
    sits at the cap. A rotation of grain 1 by -d m (grows the moment) loads it: the block
    loses K_R m m on theta_1 and the moment follows the cap, d(m.M) = mu_roll R* K_N dU_n
    (dU_n = u_0x - u_1x: the entry +mu_roll R* K_N m in the theta_1 rows, u_1x column).
    The opposite rotation unloads it: the elastic block."""
    p = 0.7
    m = np.array([0.0, -math.sin(p), math.cos(p)])
    net0 = contact_network(three_grains())
    fn = float(net0.fn[0])
    ur = np.zeros((2, 3))
    ur[0] = -(MU_ROLL * fn / K_ROLL) * np.array([0.0, math.cos(p), math.sin(p)])
    net = contact_network(three_grains(ur))
    np.testing.assert_array_equal(net.rolling_displacement, ur)
    assert net.rolling_capped.tolist() == [True, False]
    np.testing.assert_allclose(net.rolling_moment[0], MU_ROLL * RSTAR * fn * m, rtol=1e-12)
    KN, KT, KR = float(net.kn[0]), float(net.kt[0]), K_ROLL * RSTAR**2
    want_el = elastic_block(KN, KT, KR, K_TW)
    want_pl = want_el.copy()
    want_pl[3:, 3:] -= KR * np.outer(m, m)
    want_pl[3:, 0] += MU_ROLL * RSTAR * KN * m
    d = 1e-9
    B, (roll, twist) = grain_block(net, -d * m)
    assert roll.tolist() == [True, False] and not twist.any()
    np.testing.assert_allclose(B, want_pl, rtol=0, atol=1e-12 * KN)
    assert abs(B[3:, 3:] @ m @ m - (2 * KT * R**2 + KR)) < 1e-9 * KR  # one spring left
    B, (roll, _) = grain_block(net, +d * m)
    assert not roll.any()
    np.testing.assert_allclose(B, want_el, rtol=0, atol=1e-12 * KN)
    # the elastic stiffness (no displacement given) keeps every spring
    lay = layout_of(net)
    dofs = np.concatenate([lay.trans(1), lay.rot(1)])
    G = rigidity_matrix(net, lay)
    K = (G.T @ contact_stiffness(net) @ G + rotational_stiffness(net, lay)).toarray()
    np.testing.assert_allclose(K[np.ix_(dofs, dofs)], want_el, rtol=0, atol=1e-12 * KN)


def test_twisting_spring_at_its_cap_by_hand():
    """Contact B = (1, 2) with theta = -mu_t F_N / k_twist: its twisting moment by 1 on 2,
    -k_twist theta = mu_t F_N (along n = e_x), sits at the cap. A twist theta_1 = +d e_x
    ((theta_1 - theta_2).n > 0) loads it: k_twist leaves the theta_1x entry and the moment
    follows mu_t F_crit, d M_t = mu_t K_N dU_n (dU_n = u_1x - u_2x: +mu_t K_N at (theta_1x,
    u_1x)); -d e_x unloads it."""
    net0 = contact_network(three_grains())
    fn = float(net0.fn[1])
    net = contact_network(three_grains(tw=np.array([0.0, -MU_TW * fn / K_TW])))
    assert net.twisting_capped.tolist() == [False, True]
    assert not net.rolling_capped.any()
    KN, KT, KR = float(net.kn[1]), float(net.kt[1]), K_ROLL * RSTAR**2
    want_el = elastic_block(KN, KT, KR, K_TW)
    want_pl = want_el.copy()
    want_pl[3, 3] -= K_TW
    want_pl[3, 0] += MU_TW * KN
    B, (roll, twist) = grain_block(net, np.array([1e-9, 0, 0]))
    assert twist.tolist() == [False, True] and not roll.any()
    np.testing.assert_allclose(B, want_pl, rtol=0, atol=1e-12 * KN)
    B, (_, twist) = grain_block(net, np.array([-1e-9, 0, 0]))
    assert not twist.any()
    np.testing.assert_allclose(B, want_el, rtol=0, atol=1e-12 * KN)


@pytest.fixture(scope="module")
def compressed():
    """dense_500 with rolling and twisting resistance (PACKING), compressed along z by 1e-5
    at a constant strain rate (20,000 steps, Numba), and the state at the end of it."""
    from openmm_gran.engine.cell import Loading
    from openmm_gran.engine.simulation import Simulation
    from openmm_gran.files.state_file import load_state

    st = load_state(data_file("dense_500.h5"))
    st.contact_model = dataclasses.replace(st.contact_model, **PACKING)
    sim = Simulation(st, platform="Numba", properties={"threads": 1})
    sim.run(1000)
    rate = 1e-5 / (20000 * sim.dt)
    sim.set_loading(Loading.mixed([("strain_rate", 0.0)] * 2 + [("strain_rate", rate)]))
    sim.run(20000)
    return sim, sim.state()


def test_history_read_from_a_state_file_is_the_engines(compressed, tmp_path):
    """The history of the state written by the engine and read back gives the network the
    engine's rolling displacements and twist angles, bit for bit (matched on the pairs),
    as does the network of the running engine (Simulation.contacts)."""
    from openmm_gran.analysis.network import match_pairs
    from openmm_gran.engine.backends.base import ROLLING_KEY, TWIST_KEY
    from openmm_gran.files.state_file import load_state, save_state

    sim, st = compressed
    path = tmp_path / "rolled.h5"
    save_state(st, path)
    net = contact_network(load_state(path))
    d = sim.backend.pull()
    q = match_pairs(d.pi, d.pj, d.img, net.i, net.j, net.image, st.n)
    assert np.all(q >= 0) and net.nc > 1000
    ur, tw = d.extras[ROLLING_KEY][q], d.extras[TWIST_KEY][q]
    assert np.abs(ur).max() > 0 and np.abs(tw).max() > 0
    np.testing.assert_array_equal(net.rolling_displacement, ur)
    np.testing.assert_array_equal(net.twist_angle, tw)
    c = sim.contacts()
    q = match_pairs(c.pairs[:, 0], c.pairs[:, 1], c.image, net.i, net.j, net.image, st.n)
    np.testing.assert_array_equal(c.rolling_displacement[q], ur)
    np.testing.assert_array_equal(c.twist_angle[q], tw)


def test_elastoplastic_moduli_match_dem_loading_increment(compressed):
    """Under way in the compression, the network of the engine (its normal forces, viscous
    part included, are those the caps take) has hundreds of contacts at their rolling and
    twisting caps. The elastoplastic column C[:, 2] (the capped contacts that the
    compression loads plastic) against the engine's stress response to 1e-7 more of the
    same compression at the same rate. Measured: DEM (47.74, 47.68, 546.12) MPa,
    elastoplastic (47.48, 47.50, 546.33), elastic (40.29, 40.62, 561.74)."""
    from probes.moduli import compute_moduli

    sim, st = compressed
    net = from_contacts(sim.contacts(), st.radius, st.lengths, st.position, st.mass, law=sim.law)
    out = compute_moduli(net, elastoplastic=True)
    assert out["rolling_capped_contacts"] > 100 and out["twisting_capped_contacts"] > 100
    col = out["elastoplastic_columns"][2]
    assert col["rolling"] > 100 and col["twisting"] > 100
    C = np.array(out["C"])[:3, 2]
    C_el = np.array(compute_moduli(net)["C"])[:3, 2]
    s0, e0 = np.diag(sim.stress()).copy(), sim.strain.copy()
    sim.run(200)
    de = (sim.strain - e0)[2]
    assert de == pytest.approx(1e-7, rel=1e-3)
    dem = (np.diag(sim.stress()) - s0) / de
    np.testing.assert_allclose(dem, C, rtol=0.01)
    assert np.max(np.abs(C_el / dem - 1)) > 0.1  # the caps matter


def test_no_contact_at_a_cap_changes_nothing():
    """dense_500 with rolling sds and twisting marshall and a history inside the caps: no
    contact capped, the moduli (elastic, and elastoplastic) those of the network without
    history, bit for bit; the marshall twisting constants of the probes and of the NumPy
    law are the formulas they replace, k_tang a^2/2 and (2/3) mu a, bit for bit."""
    from openmm_gran.contact.numpy_law import _twisting_constants
    from openmm_gran.files.state_file import load_state
    from probes.moduli import compute_moduli
    from probes.stiffness import rotational_springs

    st = load_state(data_file("dense_500.h5"))
    st.contact_model = dataclasses.replace(
        st.contact_model, **{**PACKING, "twisting": "marshall", "twisting_friction": 0.0}
    )
    bare = contact_network(st)
    rng = np.random.default_rng(0)
    nc = bare.nc
    st.contacts = Contacts(bare.contacts.pairs, bare.image, np.zeros((nc, 3)))
    # half way to the caps: |u_r| = mu_roll F_crit/(2 k_roll), |theta| = mu_t F_crit/(2 k_t)
    fc = bare.critical_force
    e = rng.normal(size=(nc, 3))
    e /= np.linalg.norm(e, axis=1)[:, None]
    st.extras["contacts/rolling_displacement"] = (0.01 * fc / 1e6)[:, None] * e
    k_t, _, mu_t, _ = bare.twisting_constants()
    st.extras["contacts/twist_angle"] = rng.choice([-0.5, 0.5], nc) * mu_t * fc / k_t
    net = contact_network(st)
    assert np.abs(net.rolling_displacement).max() > 0 and np.abs(net.twist_angle).max() > 0
    assert not net.rolling_capped.any() and not net.twisting_capped.any()
    C0 = np.array(compute_moduli(bare)["C"])
    out = compute_moduli(net)
    assert out["rolling_capped_contacts"] == out["twisting_capped_contacts"] == 0
    np.testing.assert_array_equal(np.array(out["C"]), C0)
    np.testing.assert_array_equal(np.array(compute_moduli(net, elastoplastic=True)["C"]), C0)
    # marshall: k_t = k_tang a^2/2, k_tang = K_T/a (mindlin), mu_t = (2/3) mu a
    sel = net.active
    ri, rj = net.radius[net.i[sel]], net.radius[net.j[sel]]
    rstar = ri * rj / (ri + rj)
    a = np.sqrt(np.maximum(net.overlap[sel], 0.0) * rstar)
    kt = np.asarray(net.kt[sel], float)
    ktang = np.where(a > 0, kt / np.where(a > 0, a, 1.0), 0.0)
    np.testing.assert_array_equal(rotational_springs(net)[:, 2], 0.5 * ktang * a * a)
    law = net.law
    consts = law.pair_constants(
        net.i[sel], net.j[sel], st.radius, st.material, st.materials, st.mass
    )
    k, g, mu_t = _twisting_constants(law, consts, net.overlap[sel], rstar)
    kn = law.normal_stiffness(net.overlap[sel], consts.hertz)
    old_k = np.where(a > 0, consts.alpha_t * kn / np.where(a > 0, a, 1.0), 0.0)
    np.testing.assert_array_equal(k, 0.5 * old_k * a * a)
    np.testing.assert_array_equal(mu_t, (2.0 / 3.0) * law.friction * a)
    assert not g.any()


def test_rolling_cap_of_disks_by_hand():
    """2D (disks, linear law): disk 1 between the fixed disks 0 and 2, contact (0, 1) at its
    rolling cap, u_r = -(mu_roll F_N/k_roll) e_y (moment by 0 on 1 +mu_roll R* F_N e_z). A
    spin -d e_z of disk 1 loads it: its (u_x, u_y, theta_z) block is diag(2 K_N, 2 K_T,
    2 K_T R^2 + K_R) (one rolling spring left) with mu_roll R* K_N at (theta_z, u_x); +d e_z
    unloads it: diag(2 K_N, 2 K_T, 2 K_T R^2 + 2 K_R)."""
    kn = 1e5
    c = 10 * R
    model = dataclasses.replace(
        ContactModel.linear(kn), rolling="sds", rolling_stiffness=K_ROLL, rolling_friction=MU_ROLL
    )

    def disks(ur):
        s = State(
            radius=np.full(3, R),
            position=np.array([[c - 2 * R + H0, c], [c, c], [c + 2 * R - H0, c]]),
            cell=np.diag([20 * R] * 2),
            dimension=2,
            materials=Materials.disks(),
            fixed=np.array([True, False, True]),
            contact_model=model,
            contacts=Contacts(
                np.array([[0, 1], [1, 2]]), np.zeros((2, 2), np.int64), np.zeros((2, 2))
            ),
        )
        s.extras["contacts/rolling_displacement"] = ur
        return s

    fn = float(contact_network(disks(np.zeros((2, 3)))).fn[0])
    ur = np.zeros((2, 3))
    ur[0, 1] = -MU_ROLL * fn / K_ROLL
    net = contact_network(disks(ur))
    assert net.rolling_capped.tolist() == [True, False]
    KT, KR = float(net.kt[0]), K_ROLL * RSTAR**2
    lay = layout_of(net)
    dofs = np.concatenate([lay.trans(1), lay.rot(1)])
    for spin, kr_left, slope in ((-1e-9, KR, MU_ROLL * RSTAR * kn), (1e-9, 2 * KR, 0.0)):
        U = np.zeros(lay.size)
        U[lay.rot(1)] = spin
        G, Gr = rigidity_matrix(net, lay), rotation_rows(net, lay)
        dU, dR = G @ U, Gr @ U
        K = G.T @ contact_stiffness(net, dU=dU) @ G + rotational_stiffness(net, lay, dU, dR)
        want = np.diag([2 * kn, 2 * KT, 2 * KT * R**2 + kr_left])
        want[2, 0] = slope
        np.testing.assert_allclose(K.toarray()[np.ix_(dofs, dofs)], want, rtol=0, atol=1e-12 * kn)
