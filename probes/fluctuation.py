"""The fluctuation model of La Ragione et al. [LaRagione2024], Eqs. 27-49.

Implemented from the equations, not from the appendix code, which has typos (k written
0.5 + g^2 - 1.6 g + 6 instead of 0.5 g^2 - 1.6 g + 6; eta1 = a1 (1 - 2 beta1) - 4 beta2
instead of (1 - 2 beta1 - 4 beta2) a1; (2 + E1 + E3)^2 and (2 + E1^2 + E3^2) in W2 instead of
(2 E11 + E33)^2 and (2 E11^2 + E33^2); unbalanced parentheses in the integrands).

Sign convention: strains positive in compression (the paper's Rendulic plane, Fig. 5).
Theta is the volume strain, gamma the shear strain of the triaxial path, both positive in
axial compression; theta is the angle of the contact direction from the axial axis y3,
R = Theta - 2 gamma + 6 gamma cos^2 theta (Eq. 17, delta = (D/3) R). Forward-loading probes
(Eq. 44 and after): dE33 = rho sin(alpha), dE11 = dE22 = rho cos(alpha)/sqrt(2) (compression
positive), alpha in [110, 160] degrees: axial compression with lateral extension, the
paper's "dE33 < 0, dE11 = dE22 > 0" in its tension-positive wording and the appendix's
E3 = -sin(alpha), E1 = -cos(alpha)/sqrt(2) (strain negative in compression). The text's
"dE11 = -rho cos(alpha)/sqrt(2)" with compression positive would make these probes laterally
compressive, contradicting both, so we take it as a sign typo. chi = dE33/dE11 = sqrt2 tan(alpha).
Quantities are reduced: Theta0 = 1 (strains in units of the initial volume strain Theta0) and
omega = 1, which scales all eta by the same positive factor and so changes neither the sign of W2
nor the place where it vanishes.

Along the constant-pressure path, Theta(gamma) solves Eq. 43,
int_0^theta1 R^(3/2) sin(theta) dtheta = (k0/k) Theta0^(3/2), with the coordination
k = A g^2 + B g + C, g = gamma/Theta0 (paper: 0.5, -1.6, 6; k0 = 6).

Measured quantities for the comparison with DEM (:func:`theta0_from_pressure`,
:func:`reduced_path`, :func:`fit_coordination`, :func:`first_crossing`, used by the study of
``studies/laragione-004-small.toml``): Theta0 is "the volume strain associated with the
pressure at the isotropic state", from Eq. 42 inverted with the measured pressure, number
density, coordination and grain elasticity. Eq. 42 as printed, p = n G D^2 k0 Theta0^(3/2)
/ (27 sqrt(3) (1 - nu)), is not dimensionally a pressure; with the Hertz force of Eq. 15,
F = (2/3) G D^(1/2) delta^(3/2) / (1 - nu), delta = D Theta0 / 3 (Eq. 17 at gamma = 0) and
p = n k0 F D / 6 (Eq. 2, isotropic) it reads p = n G D^3 k0 Theta0^(3/2) / (27 sqrt(3)
(1 - nu)), which is the form used here (D^3; the constant 27 sqrt(3) is the paper's).

Command line: ``python -m probes.fluctuation --json [--k-fit A,B,C] [--k0 K0]``.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import TYPE_CHECKING

import numpy as np
from scipy.integrate import quad
from scipy.optimize import brentq

if TYPE_CHECKING:  # the annotations only
    from collections.abc import Iterable
    from pathlib import Path

FORWARD = (110.0, 160.0)


def betas(k: float) -> tuple[float, float]:
    """Eqs. 27-28."""
    return 3.0 / k * (166 - 11 * k) / 128, -3.0 / k * (k + 14) / 128


def deletion_angle(theta_v: float, gamma: float) -> float:
    """Eqs. 34-35."""
    if theta_v - 2 * gamma >= 0:
        return np.pi / 2
    if theta_v + 4 * gamma <= 0:  # no contact direction is compressed
        return 0.0
    return float(np.arccos(np.sqrt((2 * gamma - theta_v) / (6 * gamma))))


def _R(theta_v, gamma, th):
    return np.maximum(theta_v - 2 * gamma + 6 * gamma * np.cos(th) ** 2, 0.0)


_WEIGHTS = (
    lambda s, c: c**4 - 3 * s**2 * c**2 + 3 / 8 * s**4,
    lambda s, c: s**4 / 8,
    lambda s, c: 0.5 * s**2 * c**2 - s**4 / 8,
    lambda s, c: 0.5 * s**2,
    lambda s, c: c**2,
)


def integrals(theta_v: float, gamma: float) -> np.ndarray:
    """a1..a5 of Eq. 38 (each integrand carries the factor sin(theta))."""
    t1 = deletion_angle(theta_v, gamma)
    out = []
    for w in _WEIGHTS:

        def f(th, w=w):
            return np.sqrt(_R(theta_v, gamma, th)) * w(np.sin(th), np.cos(th)) * np.sin(th)

        out.append(quad(f, 0.0, t1, epsabs=1e-14, epsrel=1e-10, limit=200)[0])
    return np.array(out)


def pressure_integral(theta_v: float, gamma: float) -> float:
    t1 = deletion_angle(theta_v, gamma)
    return quad(
        lambda th: _R(theta_v, gamma, th) ** 1.5 * np.sin(th),
        0.0,
        t1,
        epsabs=1e-14,
        epsrel=1e-10,
        limit=200,
    )[0]


def volume_strain(gamma: float, k: float, k0: float = 6.0, theta0: float = 1.0) -> float:
    """Theta solving Eq. 43 for a given gamma and coordination k."""
    rhs = (k0 / k) * theta0**1.5

    def f(t):
        return pressure_integral(t, gamma) - rhs

    lo, hi = -4 * gamma, max(theta0, 1.0)  # at Theta = -4 gamma the integral is 0
    while f(hi) < 0:
        hi *= 2
    if f(lo) >= 0:  # cannot happen for gamma > 0: the integral vanishes at Theta = -2 gamma
        return lo
    return brentq(f, lo, hi, xtol=1e-14, rtol=1e-13)


def etas(theta_v: float, gamma: float, k: float, omega: float = 1.0) -> np.ndarray:
    """eta1..eta6 of Eq. 37 (list after Eq. 37)."""
    b1, b2 = betas(k)
    a1, a2, a3, a4, a5 = integrals(theta_v, gamma)
    f = 1 - 2 * b1 - 4 * b2
    p = 2 * np.pi * omega
    e1 = p * f * a1
    e2 = p * f * a2 - 2 * p * b2 * a4
    e3 = p * f * a2
    e4 = p * f * a3 - 2 * p * b2 * (a5 - a4)
    e5 = p * f * a3
    return np.array([e1, e2, e3, e4, e5, e5])


def stiffness_tensor(eta: np.ndarray) -> np.ndarray:
    """A_ijkm of Eq. 37 with h = y3."""
    e1, e2, e3, e4, e5, e6 = eta
    d = np.eye(3)
    h = np.array([0.0, 0.0, 1.0])
    A = (
        e1 * np.einsum("m,k,j,i->ijkm", h, h, h, h)
        + e2 * np.einsum("ij,km->ijkm", d, d)
        + e3 * (np.einsum("ik,jm->ijkm", d, d) + np.einsum("im,jk->ijkm", d, d))
        + e4 * np.einsum("km,i,j->ijkm", d, h, h)
        + e5 * np.einsum("m,k,ij->ijkm", h, h, d)
        + e6
        * (
            np.einsum("ik,j,m->ijkm", d, h, h)
            + np.einsum("jm,k,i->ijkm", d, h, h)
            + np.einsum("im,k,j->ijkm", d, h, h)
            + np.einsum("jk,i,m->ijkm", d, h, h)
        )
    )
    return A


def w2(eta: np.ndarray, alpha_deg: float | np.ndarray, rho: float = 1.0) -> float | np.ndarray:
    """W2 of Eq. 44 with dE33 = rho sin(alpha), dE11 = dE22 = rho cos(alpha)/sqrt(2)
    (compression positive; ``alpha_deg`` in degrees, ``rho`` the strain magnitude, -), for
    the six coefficients ``eta`` of Eq. 44; reduced, as the module's quantities are
    (Theta0 = omega = 1)."""
    e1, e2, e3, e4, e5, e6 = eta
    a = np.radians(alpha_deg)
    E33 = rho * np.sin(a)
    E11 = rho * np.cos(a) / np.sqrt(2)
    tr = 2 * E11 + E33
    return (
        e1 * E33**2
        + e2 * tr**2
        + 2 * e3 * (2 * E11**2 + E33**2)
        + (e4 + e5) * tr * E33
        + 4 * e6 * E33**2
    )


def quadratic(eta: np.ndarray) -> tuple[float, float, float, float]:
    """A1, A2, A3 of Eqs. 47-49 and the discriminant A2^2 - 4 A1 A3."""
    e1, e2, e3, e4, e5, e6 = eta
    A1 = e1 + e2 + 2 * e3 + e4 + e5 + 4 * e6
    A2 = 4 * e2 + 2 * e4 + 2 * e5
    A3 = 4 * (e2 + e3)
    return A1, A2, A3, A2**2 - 4 * A1 * A3


def state_at(
    g: float, k_fit: tuple[float, float, float] = (0.5, -1.6, 6.0), k0: float = 6.0
) -> dict:
    """Model state at gamma/Theta0 = g along the path."""
    A, B, C = k_fit
    k = A * g * g + B * g + C
    th = volume_strain(g, k, k0)
    eta = etas(th, g, k)
    A1, A2, A3, disc = quadratic(eta)
    b1, b2 = betas(k)
    return dict(
        gamma_over_theta0=g,
        theta_over_theta0=th,
        k=k,
        beta1=b1,
        beta2=b2,
        eta=eta.tolist(),
        A1=A1,
        A2=A2,
        A3=A3,
        discriminant=disc,
        theta1=deletion_angle(th, g),
    )


def _min_forward(eta, n=501):
    al = np.linspace(*FORWARD, n)
    w = w2(eta, al)
    k = int(np.argmin(w))
    return w[k], al[k]


def first_vanishing(
    k_fit: tuple[float, float, float] = (0.5, -1.6, 6.0),
    k0: float = 6.0,
    g_max: float = 3.0,
    dg: float = 0.01,
) -> dict:
    """First g = gamma/Theta0 where min over forward directions of W2 (normalised by
    rho^2 and the isotropic stiffness) reaches 0, and that direction alpha (degrees)."""

    def m(g):
        st = state_at(g, k_fit, k0)
        eta = np.array(st["eta"])
        w, a = _min_forward(eta)
        return w / (eta[1] + eta[2]), a, st

    prev_g, (prev_w, _, _) = 0.0, m(0.0)
    if prev_w <= 0:
        return dict(gamma_over_theta0=0.0, direction_deg=None, found=True)
    g = dg
    while g <= g_max + 1e-12:
        w, a, st = m(g)
        if w <= 0:
            gz = brentq(lambda x: m(x)[0], prev_g, g, xtol=1e-7)
            _, az, st = m(gz)
            # refine the direction: the double root of W2 in chi = E33/E11 (Eqs. 46-49)
            chi = -st["A2"] / (2 * st["A1"])
            a_chi = float(np.degrees(np.arctan(chi / np.sqrt(2.0))) % 180.0)
            if not (FORWARD[0] <= a_chi <= FORWARD[1]):
                a_chi = az
            return dict(gamma_over_theta0=gz, direction_deg=a_chi, found=True, state=st)
        prev_g, prev_w = g, w
        g += dg
    return dict(gamma_over_theta0=None, direction_deg=None, found=False)


def theta0_from_pressure(
    pressure: float,
    number_density: float,
    shear_modulus: float,
    poisson_ratio: float,
    diameter: float,
    k0: float,
) -> float:
    """Theta0 (-) of Eq. 42 (with D^3, module doc): the volume strain whose average-strain
    contact deflection delta = D Theta0 / 3 carries the isotropic pressure ``pressure`` (Pa)
    with ``number_density`` n (grains/m^3), grain shear modulus G (Pa), Poisson ratio nu,
    diameter D (m) and coordination k0 (contacts per grain)."""
    for name, v in (
        ("pressure", pressure),
        ("number_density", number_density),
        ("shear_modulus", shear_modulus),
        ("diameter", diameter),
        ("k0", k0),
    ):
        if not v > 0:
            raise ValueError(f"theta0_from_pressure: {name} must be > 0, got {v}")
    if not -1.0 < poisson_ratio < 0.5:
        raise ValueError(
            f"theta0_from_pressure: poisson_ratio must be in (-1, 0.5), got {poisson_ratio}"
        )
    c = (
        number_density
        * shear_modulus
        * diameter**3
        * k0
        / (27 * np.sqrt(3.0) * (1 - poisson_ratio))
    )
    return float((pressure / c) ** (2.0 / 3.0))


def reduced_path(eps_axial: np.ndarray, eps_lateral: np.ndarray, theta0: float) -> dict:
    """gamma/Theta0 and Theta/Theta0 along a triaxial path (axis 3 the axial one), strains
    positive in compression: with E the paper's (tension-positive) strain, E33 = -eps_axial,
    E11 = E22 = -eps_lateral, so gamma = -(E33 - E11)/2 = (eps_axial - eps_lateral)/2 and
    Theta = -(E33 + 2 E11) = eps_axial + 2 eps_lateral (small strains)."""
    ea = np.asarray(eps_axial, float)
    el = np.asarray(eps_lateral, float)
    return dict(gamma_over_theta0=(ea - el) / 2 / theta0, theta_over_theta0=(ea + 2 * el) / theta0)


def fit_coordination(
    g: np.ndarray, k: np.ndarray, g_max: float | None = None
) -> tuple[tuple[float, float, float], float]:
    """Least-squares quadratic k = A g^2 + B g + C of the coordination k against
    g = gamma/Theta0 (points with 0 <= g <= g_max), as in [LaRagione2024] Fig. 3. Returns
    (A, B, C) and the RMS deviation of the fit."""
    g = np.asarray(g, float)
    k = np.asarray(k, float)
    sel = np.isfinite(g) & np.isfinite(k) & (g >= 0)
    if g_max is not None:
        sel &= g <= g_max
    if sel.sum() < 3 or np.ptp(g[sel]) == 0:
        raise ValueError(
            f"fit_coordination: need 3 or more distinct points with 0 <= "
            f"gamma/Theta0 <= {g_max}, got {int(sel.sum())}"
        )
    A, B, C = np.polyfit(g[sel], k[sel], 2)
    rms = float(np.sqrt(np.mean((np.polyval([A, B, C], g[sel]) - k[sel]) ** 2)))
    return (float(A), float(B), float(C)), rms


def first_crossing(g: np.ndarray, w: np.ndarray) -> dict:
    """First vanishing of w(g) sampled at increasing g: the first sample with w <= 0,
    interpolated linearly from the sample before it. Returns {found, g (None when not
    found), index (first non-positive sample), bracket (g before, g at)}; a first sample
    already <= 0 gives g = that sample's g (an upper bound)."""
    g = np.asarray(g, float)
    w = np.asarray(w, float)
    for k in range(len(g)):
        if w[k] <= 0:
            if k == 0:
                return dict(found=True, g=float(g[0]), index=0, bracket=[None, float(g[0])])
            g0, g1, w0, w1 = g[k - 1], g[k], w[k - 1], w[k]
            gz = g0 + (g1 - g0) * w0 / (w0 - w1)
            return dict(found=True, g=float(gz), index=k, bracket=[float(g0), float(g1)])
    return dict(found=False, g=None, index=None, bracket=None)


def forward_cosines(
    eta: np.ndarray, alphas: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(alpha (deg), cos(dsigma, dE) = W2 / (|dsigma| |dE|)) over the forward directions,
    dsigma = A : dE with A of Eq. 37 and dE = diag(E11, E11, E33) of :func:`w2` (the
    normalisation of the DEM stress probes, probes.stress_probes)."""
    al = np.linspace(*FORWARD, 501) if alphas is None else np.asarray(alphas, float)
    A = stiffness_tensor(eta)
    a = np.radians(al)
    E = np.zeros((len(al), 3, 3))
    E[:, 0, 0] = E[:, 1, 1] = np.cos(a) / np.sqrt(2)
    E[:, 2, 2] = np.sin(a)
    S = np.einsum("ijkm,nkm->nij", A, E)
    w = np.einsum("nij,nij->n", S, E)
    return al, w / (np.linalg.norm(S, axis=(1, 2)) * np.linalg.norm(E, axis=(1, 2)))


def model_path(
    k_fit: tuple[float, float, float] | list[float], k0: float, gs: Iterable[float]
) -> list[dict]:
    """The model along the path at the reduced shear strains ``gs``: gamma/Theta0, k,
    Theta/Theta0, the smallest cos-normalised W2 over the forward directions and its
    direction (deg); points where the fitted k <= 0 are left out."""
    out = []
    for g in gs:
        if np.polyval(k_fit, g) <= 0:
            continue
        st = state_at(float(g), tuple(k_fit), k0)
        al, c = forward_cosines(np.array(st["eta"]))
        i = int(np.argmin(c))
        out.append(
            dict(
                gamma_over_theta0=float(g),
                k=st["k"],
                theta_over_theta0=st["theta_over_theta0"],
                min_normalized_w2=float(c[i]),
                direction_deg=float(al[i]),
            )
        )
    return out


def build_parser() -> argparse.ArgumentParser:
    """The command line of the probe."""
    ap = argparse.ArgumentParser(
        prog="python -m probes.fluctuation", description="Fluctuation model of [LaRagione2024]"
    )
    ap.add_argument(
        "--json", action="store_true", help="print one JSON object (keys: docs/OUTPUTS.md)"
    )
    ap.add_argument(
        "--k-fit",
        default="0.5,-1.6,6",
        metavar="A,B,C",
        help="coordination along the path, k = A g^2 + B g + C with "
        "g = gamma/Theta0 (-); default: the fit of [LaRagione2024], "
        "0.5,-1.6,6 (a negative A needs the form --k-fit=-0.2,1,6)",
    )
    ap.add_argument(
        "--k0", type=float, default=6.0, help="initial coordination k0 of the model (-)"
    )
    ap.add_argument(
        "--g-max",
        type=float,
        default=3.0,
        help="largest gamma/Theta0 (-) searched for the first vanishing of W2",
    )
    ap.add_argument(
        "--rrd", help="write the W2 circular diagrams along the path to this rerun file"
    )
    ap.add_argument("--overwrite", action="store_true", help="replace an existing --rrd file")
    from openmm_gran.cli.arguments import use

    use(ap)
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    try:
        fit = tuple(float(x) for x in args.k_fit.split(","))
        if len(fit) != 3:
            raise ValueError
    except ValueError:
        print(
            f"probes.fluctuation: error: --k-fit must be three numbers A,B,C, got {args.k_fit!r}",
            file=sys.stderr,
        )
        return 2
    if not args.k0 > 0:
        print(f"probes.fluctuation: error: --k0 must be > 0, got {args.k0}", file=sys.stderr)
        return 2
    try:
        res = first_vanishing(fit, args.k0, args.g_max)
        path = [
            state_at(g, fit, args.k0)
            for g in np.linspace(0, args.g_max, 31)
            if fit[0] * g * g + fit[1] * g + fit[2] > 0
        ]
    except (ValueError, ZeroDivisionError, FloatingPointError) as exc:
        print(
            f"probes.fluctuation: error: model evaluation failed ({exc}) for k-fit "
            f"{fit}, k0 {args.k0}",
            file=sys.stderr,
        )
        return 2
    out = dict(
        gamma_over_theta0=res["gamma_over_theta0"],
        direction_deg=res["direction_deg"],
        found=res["found"],
        k_fit=list(fit),
        k0=args.k0,
        sign_convention="strain positive in compression; dE33 = rho sin(alpha), "
        "dE11 = dE22 = rho cos(alpha)/sqrt(2)",
        forward_range_deg=list(FORWARD),
        at_vanishing=res.get("state"),
        path=path,
    )
    if args.rrd:
        try:
            record_fluctuation(args.rrd, out, overwrite=args.overwrite)
        except FileExistsError as exc:
            print(f"probes.fluctuation: error: {exc}", file=sys.stderr)
            return 2
        out["rrd"] = args.rrd
    if args.json:
        print(json.dumps(out))
    else:
        print(
            f"W2 first vanishes at gamma/Theta0 = {out['gamma_over_theta0']}, "
            f"alpha = {out['direction_deg']} deg"
        )
    return 0


def record_fluctuation(
    path: str | Path, result: dict, overwrite: bool = False, n: int = 361
) -> None:
    """W2 circular diagrams along the path of :mod:`probes.fluctuation` (module doc)."""
    from openmm_gran.files.recording import Recorder

    from ._rerun import _circle, _plane_blueprint, _polar

    al = np.linspace(0.0, 360.0, n)
    fw = (al >= FORWARD[0]) & (al <= FORWARD[1])
    bp = _plane_blueprint("/fluctuation", "W2 circular diagram ([LaRagione2024] Fig. 6)")
    with Recorder(
        path, application_id="probes-fluctuation", overwrite=overwrite, blueprint=bp
    ) as rec:
        rr, r = rec._rr, rec.rec
        r.log(
            "fluctuation/w2_zero",
            rr.LineStrips2D([_circle()], colors=[[150, 150, 150]]),
            static=True,
        )
        for k, st in enumerate(result["path"]):
            eta = np.array(st["eta"], float)
            w = w2(eta, al)
            wmax = float(np.max(np.abs(w))) or 1.0
            r.set_time("path_state", sequence=k)
            r.log("fluctuation/w2_diagram", rr.LineStrips2D([_polar(al, 1.0 + w / wmax)]))
            r.log("fluctuation/gamma_over_theta0", rr.Scalars(float(st["gamma_over_theta0"])))
            r.log("fluctuation/k", rr.Scalars(float(st["k"])))
            r.log("fluctuation/discriminant", rr.Scalars(float(st["discriminant"])))
            r.log(
                "fluctuation/min_w2_forward", rr.Scalars(float(np.min(w[fw]) / (eta[1] + eta[2])))
            )


if __name__ == "__main__":
    sys.exit(main())
