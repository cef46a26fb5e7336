"""Each coefficient of the fluctuation model of [LaRagione2024] (probes.fluctuation) by hand.

The published values (gamma/Theta0 = 0.93, alpha = 150 deg, tests/test_probes_fluctuation.py)
are quoted to 3 %, which lets a 10 % error in one eta pass. Here every coefficient is
computed in the test from the formulas documented in probes/fluctuation.py (the paper's
equations as the module transcribes them, not calls into the module):

* Eqs. 27-28: beta1 = (3/k)(166 - 11 k)/128, beta2 = -(3/k)(k + 14)/128;
* Eq. 17: R(theta) = Theta - 2 gamma + 6 gamma cos^2(theta); Eqs. 34-35: contacts with R < 0
  are deleted, cos^2(theta1) = (2 gamma - Theta)/(6 gamma) when Theta < 2 gamma;
* Eq. 38: a_i = int_0^theta1 sqrt(R) w_i sin(theta) dtheta with, s = sin, c = cos,
  w1 = c^4 - 3 s^2 c^2 + 3 s^4/8, w2 = s^4/8, w3 = s^2 c^2/2 - s^4/8, w4 = s^2/2, w5 = c^2;
* list after Eq. 37 (omega = 1, f = 1 - 2 beta1 - 4 beta2, p = 2 pi):
  eta1 = p f a1, eta2 = p f a2 - 2 p beta2 a4, eta3 = p f a2,
  eta4 = p f a3 - 2 p beta2 (a5 - a4), eta5 = eta6 = p f a3;
* Eq. 43: int_0^theta1 R^(3/2) sin(theta) dtheta = (k0/k) Theta0^(3/2);
* Eqs. 47-49: W2 / dE11^2 = A1 chi^2 + A2 chi + A3, chi = dE33/dE11, obtained here from
  the contraction dE : A : dE of the Eq. 37 tensor at three chi;
* Eq. 42 (with D^3, module doc): p = n G D^3 k0 Theta0^(3/2) / (27 sqrt(3) (1 - nu)).

Point 1 is exact: at Theta = 2 gamma = 1/3, R = 6 gamma cos^2 = cos^2 theta, so
sqrt(R) = x (x = cos theta, no deletion) and every a_i is a polynomial integral in x:
a = (-1/48, 1/48, 1/48, 1/8, 1/4); with k = 6, beta1 = 25/64, beta2 = -5/64, f = 17/32.
Point 2 (Theta = 0.2, gamma = 0.5, k = 5.3, deletion active) and point 3 (Theta = 1,
gamma = 0.3, k = 6.7) are generic (eta2 != eta4 there): the a_i by Gauss-Legendre in x.
"""

import numpy as np
import pytest

from probes import fluctuation as fl

TWO_PI = 2 * np.pi


def hand_betas(k):
    return 3.0 / k * (166 - 11 * k) / 128, -3.0 / k * (k + 14) / 128


def hand_integrals(T, g, order=600):
    """a1..a5 and the Eq. 43 integral, x = cos(theta) from x0 = cos(theta1) to 1, with
    x = x0 + (1 - x0) u^2 (u in [0, 1]), which removes the square-root edge of sqrt(R) at
    the deletion angle (R ~ x - x0 there): Gauss-Legendre in u."""
    x0 = np.sqrt((2 * g - T) / (6 * g)) if T < 2 * g else 0.0
    us, ws = np.polynomial.legendre.leggauss(order)
    u = 0.5 * (us + 1)
    x = x0 + (1 - x0) * u * u
    w = 0.5 * ws * 2 * (1 - x0) * u
    R = T - 2 * g + 6 * g * x * x
    assert R.min() > -1e-12
    R = np.maximum(R, 0.0)
    s2 = 1 - x * x
    weights = [
        x**4 - 3 * s2 * x * x + 3 / 8 * s2**2,
        s2**2 / 8,
        0.5 * s2 * x * x - s2**2 / 8,
        0.5 * s2,
        x * x,
    ]
    return np.array([np.sum(w * np.sqrt(R) * f) for f in weights]), np.sum(w * R**1.5)


def hand_etas(a, k):
    b1, b2 = hand_betas(k)
    f = 1 - 2 * b1 - 4 * b2
    a1, a2, a3, a4, a5 = a
    p = TWO_PI
    return np.array(
        [
            p * f * a1,
            p * f * a2 - 2 * p * b2 * a4,
            p * f * a2,
            p * f * a3 - 2 * p * b2 * (a5 - a4),
            p * f * a3,
            p * f * a3,
        ]
    )


def test_exact_point_theta_equals_two_gamma():
    T, g, k = 1 / 3, 1 / 6, 6.0
    b1, b2 = fl.betas(k)
    assert b1 == pytest.approx(25 / 64, rel=1e-14)
    assert b2 == pytest.approx(-5 / 64, rel=1e-14)
    assert fl.deletion_angle(T, g) == pytest.approx(np.pi / 2, rel=1e-14)
    a_exact = np.array([-1 / 48, 1 / 48, 1 / 48, 1 / 8, 1 / 4])
    np.testing.assert_allclose(fl.integrals(T, g), a_exact, rtol=1e-9, atol=1e-12)
    # Eq. 43: int_0^1 x^3 dx = 1/4 = k0/k at Theta0 = 1, so k = 24 (k0 = 6) gives Theta = 1/3
    assert fl.pressure_integral(T, g) == pytest.approx(0.25, rel=1e-10)
    assert fl.volume_strain(g, 24.0, 6.0) == pytest.approx(T, rel=1e-10)
    f = 17 / 32
    eta = TWO_PI * np.array(
        [-f / 48, f / 48 + 10 / 64 / 8, f / 48, f / 48 + 10 / 64 * (1 / 4 - 1 / 8), f / 48, f / 48]
    )
    got = fl.etas(T, g, k)
    for i in range(6):
        assert got[i] == pytest.approx(eta[i], rel=1e-9), f"eta{i + 1}"


@pytest.mark.parametrize("T, g, k", [(0.2, 0.5, 5.3), (1.0, 0.3, 6.7)])
def test_each_eta_by_hand_at_a_generic_point(T, g, k):
    a, pint = hand_integrals(T, g)
    np.testing.assert_allclose(fl.integrals(T, g), a, rtol=1e-9, atol=1e-14)
    assert fl.pressure_integral(T, g) == pytest.approx(pint, rel=1e-9)
    b1, b2 = hand_betas(k)
    assert fl.betas(k) == pytest.approx((b1, b2), rel=1e-14)
    eta = hand_etas(a, k)
    assert abs(eta[1] - eta[3]) > 0.05 * abs(eta[1])  # the point tells eta2 from eta4
    got = fl.etas(T, g, k)
    for i in range(6):
        assert got[i] == pytest.approx(eta[i], rel=1e-9), f"eta{i + 1}"
    # omega scales every eta (the module's reduced units, omega = 1)
    np.testing.assert_allclose(fl.etas(T, g, k, omega=2.5), 2.5 * eta, rtol=1e-7)


@pytest.mark.parametrize("T, g, k", [(0.2, 0.5, 5.3), (1.0, 0.3, 6.7)])
def test_quadratic_coefficients_from_the_tensor(T, g, k):
    """A1, A2, A3 of Eqs. 47-49: the quadratic in chi through three contractions of the
    Eq. 37 tensor built from the hand-computed eta, against probes.fluctuation.quadratic and
    w2 (computed from the module's eta)."""
    eta = hand_etas(hand_integrals(T, g)[0], k)
    A = fl.stiffness_tensor(eta)
    chis = np.array([-1.0, 0.5, 2.0])
    vals = [np.einsum("ijkm,km,ij->", A, np.diag([1, 1, c]), np.diag([1, 1, c])) for c in chis]
    A1, A2, A3 = np.polyfit(chis, vals, 2)
    got = fl.quadratic(fl.etas(T, g, k))
    assert got[0] == pytest.approx(A1, rel=1e-7)
    assert got[1] == pytest.approx(A2, rel=1e-7)
    assert got[2] == pytest.approx(A3, rel=1e-7)
    assert got[3] == pytest.approx(A2**2 - 4 * A1 * A3, rel=1e-6, abs=1e-12 * A2**2)
    # W2 along dE = (cos a/sqrt 2, cos a/sqrt 2, sin a): the same quadratic
    for alpha in (120.0, 150.0):
        r = np.radians(alpha)
        e11, e33 = np.cos(r) / np.sqrt(2), np.sin(r)
        chi = e33 / e11
        assert fl.w2(fl.etas(T, g, k), alpha) == pytest.approx(
            e11**2 * (A1 * chi**2 + A2 * chi + A3), rel=1e-7
        )


def test_theta0_from_pressure_by_hand():
    """Eq. 42 with D^3: glass (G = E/(2(1+nu)) = 26.9 GPa), D = 1 mm, k0 = 6, Theta0 =
    1e-3 -> p; the inverse must return Theta0."""
    E, nu, D, k0, th0 = 70e9, 0.3, 1e-3, 6.0, 1e-3
    G = E / (2 * (1 + nu))
    n = 0.6 / (np.pi / 6 * D**3)
    p = n * G * D**3 * k0 * th0**1.5 / (27 * np.sqrt(3) * (1 - nu))
    assert fl.theta0_from_pressure(p, n, G, nu, D, k0) == pytest.approx(th0, rel=1e-12)
    # the Hertz route it stands for (module doc): F = (2/3) G D^0.5 delta^1.5/(1 - nu),
    # delta = D Theta0/3, p = n k0 F D/6: (2/3)(1/3^1.5)(1/6) = 1/(27 sqrt 3), the same p
    F = 2 / 3 * G * np.sqrt(D) * (D * th0 / 3) ** 1.5 / (1 - nu)
    assert n * k0 * F * D / 6 == pytest.approx(p, rel=1e-12)
