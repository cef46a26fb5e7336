"""Transversely isotropic constants about the loading axis (probes.moduli, issue 20 item 5).

C is built here from five engineering constants (E_L, E_T, nu_LT, nu_TT, G_LT) about each
axis in turn, by inverting the textbook compliance, and the constants are recovered."""

import numpy as np
import pytest

from probes.moduli import derived_constants, transversely_isotropic

CONST = dict(E_L=310e6, E_T=205e6, nu_LT=0.21, nu_TT=0.34, G_LT=95e6)
VOIGT_SHEAR = {frozenset((1, 2)): 3, frozenset((0, 2)): 4, frozenset((0, 1)): 5}


def ti_stiffness(axis, E_L, E_T, nu_LT, nu_TT, G_LT):
    """6x6 C (engineering Voigt 11, 22, 33, 23, 13, 12) of a transversely isotropic medium
    with symmetry axis ``axis``: the inverse of its compliance, written entry by entry."""
    S = np.zeros((6, 6))
    lat = [k for k in range(3) if k != axis]
    S[axis, axis] = 1 / E_L
    for t in lat:
        S[t, t] = 1 / E_T
        S[axis, t] = S[t, axis] = -nu_LT / E_L
    S[lat[0], lat[1]] = S[lat[1], lat[0]] = -nu_TT / E_T
    G_TT = E_T / (2 * (1 + nu_TT))
    S[VOIGT_SHEAR[frozenset(lat)], VOIGT_SHEAR[frozenset(lat)]] = 1 / G_TT
    for t in lat:
        k = VOIGT_SHEAR[frozenset((axis, t))]
        S[k, k] = 1 / G_LT
    return np.linalg.inv(S)


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_constants_recovered_about_each_axis(axis):
    C = ti_stiffness(axis, **CONST)
    ti = transversely_isotropic(C, axis)
    for k, v in CONST.items():
        assert ti[k] == pytest.approx(v, rel=1e-10), k
    G_TT = CONST["E_T"] / (2 * (1 + CONST["nu_TT"]))
    assert ti["G_TT"] == pytest.approx(G_TT, rel=1e-10)
    assert ti["C44"] == pytest.approx(ti["C44_eq10"], rel=1e-10)  # Eq. 10
    assert ti["C11"] == pytest.approx(C[axis, axis], rel=1e-12)
    assert ti["axis"] == axis


def test_derived_constants_default_axis_is_z():
    """The default symmetry axis is z, the axis of the oedometric and triaxial loadings, in
    both the new key and the former one (Roux's "axis 1" = the symmetry axis)."""
    C = ti_stiffness(2, **CONST)
    d = derived_constants(C)
    ti = d["transversely_isotropic"]
    assert ti["axis"] == 2
    for key in ("transversely_isotropic", "transversely_isotropic_axis1"):
        t = d[key]
        assert t["C11"] == pytest.approx(C[2, 2], rel=1e-12)
        assert t["C22"] == pytest.approx(C[0, 0], rel=1e-12)
        assert t["C12"] == pytest.approx(C[0, 2], rel=1e-12)
        assert t["C23"] == pytest.approx(C[0, 1], rel=1e-12)
        assert t["C44"] == pytest.approx(C[5, 5], rel=1e-12)  # shear in the xy plane
        assert t["C55"] == pytest.approx(C[3, 3], rel=1e-12)
    assert ti["E_L"] == pytest.approx(CONST["E_L"], rel=1e-10)
    # an isotropic medium: C11 = C22 = B + 4G/3, C44 = C55 = G whatever the axis
    B, G = 2e8, 1.2e8
    iso = np.zeros((6, 6))
    iso[:3, :3] = B - 2 * G / 3
    iso[np.arange(3), np.arange(3)] = B + 4 * G / 3
    iso[np.arange(3, 6), np.arange(3, 6)] = G
    for axis in range(3):
        t = derived_constants(iso, axis)["transversely_isotropic"]
        assert t["C11"] == pytest.approx(B + 4 * G / 3) and t["C22"] == pytest.approx(t["C11"])
        assert t["C44"] == pytest.approx(G) and t["C55"] == pytest.approx(G)
        assert t["E_L"] == pytest.approx(9 * B * G / (3 * B + G))
        assert t["nu_LT"] == pytest.approx((3 * B - 2 * G) / (2 * (3 * B + G)))


def test_bad_input():
    with pytest.raises(ValueError, match="axis"):
        transversely_isotropic(np.eye(6), 3)
    with pytest.raises(ValueError, match="6x6"):
        transversely_isotropic(np.eye(3))


def test_moduli_of_a_network_carry_the_axis_wave_speeds():
    """compute_moduli: the Christoffel speeds about --axis from its own C and density."""
    from openmm_gran.analysis.fabric import wave_speeds
    from probes import lattices
    from probes.moduli import compute_moduli
    from probes.network import contact_network

    net = contact_network(lattices.fcc(2, overlap=3e-7))
    for axis in (0, 2):
        m = compute_moduli(net, axis=axis)
        w = wave_speeds(np.array(m["C"]), m["density"], axis)
        assert m["wave_speeds"]["along"] == w["along"] and m["wave_speeds"]["axis"] == axis
        assert m["transversely_isotropic"]["axis"] == axis
        C = np.array(m["C"])
        assert m["wave_speeds"]["along"]["V_P"] == pytest.approx(
            np.sqrt(C[axis, axis] / m["density"]), rel=1e-10
        )  # cubic: along a cube axis
