"""Anisotropy and homogeneity of a packing about an axis: the contact-orientation
distribution P(cos θ) with its Legendre fits, slab profiles of Φ and z, and the wave speeds
of a tensor of moduli (issue 20 items 2-3; [Roux-lectures-1] "Simulating the pluviation
process: results"; [Roux-review] Eqs. 14-17; [Roux-lectures-1] V_P, V_S).

It lives in ``openmm_gran`` beside :mod:`openmm_gran.analysis.measures` because it needs only NumPy,
a State and its contact network: a protocol (a deposit, an oedometric assembly) calls it
without the probes; the wave speeds take the tensor C as an array (from
:func:`probes.moduli.compute_moduli` or anywhere) and the density.

* :func:`orientation_distribution`: x = |cos θ| = |n_axis| of the contact normals, the
  histogram of its density P(x) on [0, 1] (∫ P dx = 1: P = 2p of [Roux-review] Eq. 14), and
  its expansion in even Legendre polynomials to order 4 (two coefficients, the solid line
  of the slides) and 6 (dotted), in [Roux-review]'s normalisation

      P(x) = 1 + A2 (3x² − 1) + A4 (35x⁴ − 30x² + 3) + A6 (231x⁶ − 315x⁴ + 105x² − 5),

  A_l = (2l + 1) <P_l(x)> / k_l with P_l the Legendre polynomial and k_l = 2, 8, 16 (the
  leading factors above): the L2 projection of P on the polynomials (they are orthogonal on
  [0, 1]), so A2 and A4 are the same in both fits, and A2 = (15/4)(<x²> − 1/3),
  A4 = (9/64)(35<x⁴> − 30<x²> + 3) as [Roux-review] Eqs. 15, 17. Each fit's r.m.s.
  deviation from the histogram is reported.
* :func:`slab_profiles`: the cell cut into ``n_slabs`` slabs normal to the axis. Φ of a slab
  is the exact volume of the grains' parts inside it (spherical caps; circular segments for
  disks) over the slab volume; z the contacts per grain of the grains whose centres lie in
  it, z* the same over its non-rattlers, x0 its rattler fraction. Boundary slabs: along a
  periodic axis nothing is a boundary (a grain across the cell's face counts in the slabs on
  both sides through its image); with ``bounds`` = (lo, hi) (a deposit on a floor) the slabs
  tile [lo, hi], the parts of grains outside it are not counted and the first and last slabs
  include the void along the bounding plane: nothing is excluded, and those slabs show it.
* :func:`wave_speeds`: plane-wave speeds from the Christoffel equation
  det(C_ijkl n_j n_l − ρ V² δ_ik) = 0 along the axis and across it (the two other axes), the
  modes named by their polarisation: P (along n), SV (polarised along the axis), SH (in the
  transverse plane). For a transversely isotropic C about the axis: along, V_P = √(C11/ρ),
  V_S = √(C55/ρ); across, V_P = √(C22/ρ), V_SV = √(C55/ρ), V_SH = √(C44/ρ) (Voigt labels of
  [Roux-review] Eq. 9, 1 = the axis). ρ is the density of the sample, ρ_grain Φ (kg/m³;
  in 2D the mass per unit area, C in N/m).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # the annotations only
    import argparse
    from collections.abc import Sequence

    from openmm_gran.state.state import State

#: leading coefficient k_l of Q_l = k_l P_l (Q2 = 3x² − 1, Q4 = 35x⁴ − ..., Q6 = 231x⁶ − ...)
_LEADING = {2: 2.0, 4: 8.0, 6: 16.0}


def _legendre(l: int, x):
    return np.polynomial.legendre.Legendre.basis(l)(x)


def legendre_coefficients(x: np.ndarray, order: int = 6) -> dict:
    """{"A2": ..., "A4": ..., ("A6")}: the coefficients of P(x) = 1 + Σ A_l Q_l(x) for the
    samples x = |n_axis| in [0, 1] (module doc), up to even ``order``."""
    x = np.asarray(x, float)
    if x.size == 0:
        raise ValueError("legendre_coefficients: no orientations")
    return {
        f"A{l}": float((2 * l + 1) * np.mean(_legendre(l, x)) / _LEADING[l])
        for l in range(2, int(order) + 1, 2)
    }


def legendre_density(x: np.ndarray, coefficients: dict) -> np.ndarray:
    """P(x) = 1 + Σ A_l Q_l(x) of ``coefficients`` (from :func:`legendre_coefficients`)."""
    x = np.asarray(x, float)
    out = np.ones_like(x)
    for key, a in coefficients.items():
        l = int(key[1:])
        out = out + a * _LEADING[l] * _legendre(l, x)
    return out


def orientation_distribution(normals: np.ndarray, axis: int = 2, bins: int = 20) -> dict:
    """P(|cos θ|) of the unit ``normals`` (Nc, 3) about ``axis`` and its Legendre fits to
    orders 4 and 6 (module doc). Returns edges, centres, density (∫ = 1), counts, n, and
    ``order4`` / ``order6``: the coefficients and the r.m.s. deviation of the fit from the
    histogram."""
    n = np.asarray(normals, float)
    if n.ndim != 2 or n.shape[1] != 3:
        raise ValueError(f"orientation_distribution: normals must be (Nc, 3), got {n.shape}")
    if axis not in (0, 1, 2):
        raise ValueError(f"orientation_distribution: axis must be 0, 1 or 2, got {axis!r}")
    if len(n) == 0:
        raise ValueError("orientation_distribution: no contacts")
    x = np.clip(np.abs(n[:, axis]), 0.0, 1.0)
    counts, edges = np.histogram(x, bins=int(bins), range=(0.0, 1.0))
    density = counts / (len(x) * np.diff(edges))
    centres = 0.5 * (edges[1:] + edges[:-1])
    out = dict(
        axis=int(axis),
        n=int(len(x)),
        edges=edges.tolist(),
        centres=centres.tolist(),
        counts=counts.tolist(),
        density=density.tolist(),
    )
    for order in (4, 6):
        c = legendre_coefficients(x, order)
        # the mean of the fit over each bin (exact: the antiderivative of a polynomial)
        fit = _bin_means(c, edges)
        out[f"order{order}"] = dict(c, rms_deviation=float(np.sqrt(np.mean((fit - density) ** 2))))
    return out


def _bin_means(coefficients: dict, edges) -> np.ndarray:
    p = np.polynomial.Polynomial([1.0])
    for key, a in coefficients.items():
        l = int(key[1:])
        p = p + a * _LEADING[l] * np.polynomial.Polynomial(
            np.polynomial.legendre.leg2poly(np.eye(l + 1)[l])
        )
    P = p.integ()
    edges = np.asarray(edges, float)
    return (P(edges[1:]) - P(edges[:-1])) / np.diff(edges)


def _part_volume(radius, t0, t1, dimension: int):
    """Volume (area in 2D) of the part of a sphere (disk) of ``radius`` centred at 0 between
    the planes (lines) at t0 < t1, elementwise."""
    R = np.asarray(radius, float)
    a, b = np.clip(t0, -R, R), np.clip(t1, -R, R)
    if dimension == 3:

        def F(t):
            return np.pi * (R**2 * t - t**3 / 3.0)
    else:

        def F(t):
            return t * np.sqrt(np.maximum(R**2 - t**2, 0.0)) + R**2 * np.arcsin(
                np.clip(t / R, -1.0, 1.0)
            )

    return np.where(b > a, F(b) - F(a), 0.0)


def slab_profiles(
    state: State,
    axis: int = 2,
    n_slabs: int = 10,
    bounds: Sequence[float] | None = None,
    frictionless: bool | None = None,
) -> dict:
    """Φ, z, z*, x0 and the grain count of ``n_slabs`` slabs normal to ``axis`` (module doc;
    ``bounds`` = (lo, hi) for a bounded axis, default the periodic cell [0, L))."""
    from openmm_gran.analysis import measures

    d = int(getattr(state, "dimension", 3))
    if axis not in range(d):
        raise ValueError(f"slab_profiles: axis must be in 0..{d - 1}, got {axis!r}")
    if int(n_slabs) < 1:
        raise ValueError(f"slab_profiles: n_slabs must be >= 1, got {n_slabs}")
    L = np.diag(np.asarray(state.cell, float))[:d]
    periodic = bounds is None
    lo, hi = (0.0, float(L[axis])) if periodic else map(float, bounds)
    if not hi > lo:
        raise ValueError(f"slab_profiles: bounds must be (lo, hi) with hi > lo, got {bounds}")
    edges = np.linspace(lo, hi, int(n_slabs) + 1)
    c = np.asarray(state.position, float)[:, axis]
    if periodic:
        c = np.mod(c, L[axis])
    R = np.asarray(state.radius, float)
    shifts = (-L[axis], 0.0, L[axis]) if periodic else (0.0,)
    vol = np.zeros(len(edges) - 1)
    for s in shifts:
        t0 = edges[None, :-1] - (c[:, None] + s)
        t1 = edges[None, 1:] - (c[:, None] + s)
        vol += _part_volume(R[:, None], t0, t1, d).sum(axis=0)
    cross = float(np.prod(np.delete(L, axis)))
    phi = vol / (cross * np.diff(edges))
    return dict(
        axis=int(axis),
        periodic=periodic,
        edges=edges.tolist(),
        centres=(0.5 * (edges[1:] + edges[:-1])).tolist(),
        phi=phi.tolist(),
        **_slab_coordination(state, c, edges, frictionless, d, measures),
    )


def _slab_coordination(state, c, edges, frictionless, d, measures) -> dict:
    net = measures.contact_network(state)
    fr = (
        bool(state.contact_model.law().frictionless) if frictionless is None else bool(frictionless)
    )
    counts = measures.contact_counts(net.pairs, state.n)
    rat, keep = measures.backbone(net.pairs, state.n, fr, dimension=d)
    bb = measures.contact_counts(np.asarray(net.pairs).reshape(-1, 2)[keep], state.n)
    slab = np.clip(np.searchsorted(edges, c, side="right") - 1, -1, len(edges) - 1)
    nan = float("nan")
    z, zs, x0, ng = [], [], [], []
    for k in range(len(edges) - 1):
        m = slab == k
        ng.append(int(m.sum()))
        z.append(float(counts[m].mean()) if m.any() else nan)
        x0.append(float(rat[m].mean()) if m.any() else nan)
        b = m & ~rat
        zs.append(float(bb[b].mean()) if b.any() else nan)
    return dict(z=z, z_star=zs, x0=x0, grains=ng)


# ------------------------------------------------------------------ wave speeds
def _voigt_pairs(d: int):
    return [(0, 0), (1, 1), (2, 2), (1, 2), (0, 2), (0, 1)] if d == 3 else [(0, 0), (1, 1), (0, 1)]


def full_tensor(C: np.ndarray) -> np.ndarray:
    """c_ijkl (d, d, d, d) of an engineering-Voigt C (6x6 over 11, 22, 33, 23, 13, 12, or
    3x3 over 11, 22, 12 in 2D): c_ijkl = C_IJ with I = (ij), J = (kl)."""
    C = 0.5 * (np.asarray(C, float) + np.asarray(C, float).T)
    d = {6: 3, 3: 2}.get(C.shape[0])
    if d is None or C.shape != (C.shape[0], C.shape[0]):
        raise ValueError(f"full_tensor: C must be 6x6 (3D) or 3x3 (2D), got {C.shape}")
    pairs = _voigt_pairs(d)
    c = np.zeros((d,) * 4)
    for I, (i, j) in enumerate(pairs):
        for J, (k, l) in enumerate(pairs):
            for a, b in {(i, j), (j, i)}:
                for e, f in {(k, l), (l, k)}:
                    c[a, b, e, f] = C[I, J]
    return c


def christoffel(
    C: np.ndarray, direction: np.ndarray, density: float
) -> tuple[np.ndarray, np.ndarray]:
    """(speeds (d,), m/s, polarisations (d, d) as columns) of the plane waves along the
    unit ``direction``: the eigenpairs of Γ_ik/ρ = c_ijkl n_j n_l/ρ, ascending, with ``C``
    the moduli (engineering-Voigt matrix, :func:`full_tensor`; Pa, N/m for disks) and
    ``density`` ρ that of the sample (kg/m³; kg/m² for disks)."""
    c = full_tensor(C)
    n = np.asarray(direction, float)
    n = n / np.linalg.norm(n)
    w, v = np.linalg.eigh(np.einsum("ijkl,j,l->ik", c, n, n) / float(density))
    return np.sqrt(np.maximum(w, 0.0)), v


def wave_speeds(C: np.ndarray, density: float, axis: int = 2) -> dict:
    """V_P and V_S along ``axis`` and across it (module doc), m/s; ``across`` is the mean
    over the other axes (their values in ``across_each``)."""
    if not (np.isfinite(density) and density > 0):
        raise ValueError(f"wave_speeds: density must be > 0, got {density}")
    d = {6: 3, 3: 2}.get(np.asarray(C).shape[0])
    if d is None or axis not in range(d):
        raise ValueError(f"wave_speeds: axis must be in 0..{(d or 3) - 1}, got {axis!r}")
    e = np.eye(d)
    V, pol = christoffel(C, e[axis], density)
    p = int(np.argmax(np.abs(pol[axis])))
    shear = [float(V[k]) for k in range(d) if k != p]
    out = dict(
        axis=int(axis), along=dict(V_P=float(V[p]), V_S=float(np.mean(shear)), V_S_modes=shear)
    )
    each = []
    for b in (k for k in range(d) if k != axis):
        V, pol = christoffel(C, e[b], density)
        p = int(np.argmax(np.abs(pol[b])))
        sv = int(np.argmax(np.where(np.arange(d) == p, -1.0, np.abs(pol[axis]))))
        row = dict(direction=int(b), V_P=float(V[p]), V_SV=float(V[sv]))
        if d == 3:
            row["V_SH"] = float(V[3 - p - sv])
        each.append(row)
    out["across"] = {k: float(np.mean([r[k] for r in each])) for k in each[0] if k != "direction"}
    out["across_each"] = each
    return out


# ------------------------------------------------------------------ command line
def build_parser() -> argparse.ArgumentParser:
    import argparse

    p = argparse.ArgumentParser(
        prog="python -m openmm_gran.analysis.fabric",
        description="Anisotropy and homogeneity of a packing about an axis: P(|cos θ|) of "
        "the backbone contact normals with its Legendre fits to orders 4 and 6, "
        "and slab profiles of Φ, z, z*, x0 (keys: docs/OUTPUTS.md).",
    )
    p.add_argument("state", help="state file (openmm-gran/state HDF5, 3D)")
    p.add_argument(
        "--axis",
        type=int,
        default=2,
        choices=[0, 1, 2],
        help="symmetry axis (0 = x, 1 = y, 2 = z; default z)",
    )
    p.add_argument("--bins", type=int, default=20, help="bins of the histogram of |cos θ|")
    p.add_argument("--slabs", type=int, default=10, help="slabs of the profiles")
    p.add_argument(
        "--bounds",
        default=None,
        metavar="LO,HI",
        help="extent (m) of a bounded axis for the profiles (default: the periodic cell)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    from openmm_gran.cli.arguments import use

    return use(p)


def main(argv: list[str] | None = None) -> int:
    import json
    import sys

    from openmm_gran.files.state_file import load_state
    from openmm_gran.state.state import StateError

    args = build_parser().parse_args(argv)
    prog = "python -m openmm_gran.analysis.fabric"
    try:
        bounds = None if args.bounds is None else [float(v) for v in args.bounds.split(",")]
        if bounds is not None and len(bounds) != 2:
            raise ValueError(f"--bounds must be LO,HI, got {args.bounds!r}")
        state = load_state(args.state)
        if int(getattr(state, "dimension", 3)) != 3:
            raise ValueError(f"{args.state}: a 2D state; P(cos θ) is for spheres")
        out = _analyse(state, args.axis, args.bins, args.slabs, bounds)
    except (OSError, StateError, ValueError) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    out["file"] = args.state
    if args.json:
        print(json.dumps(out))
    else:
        o4 = out["orientation"]["order4"]
        print(
            f"axis {args.axis}: A2 = {o4['A2']:.4f}, A4 = {o4['A4']:.4f}, "
            f"A6 = {out['orientation']['order6']['A6']:.4f}; Φ per slab "
            + " ".join(f"{v:.3f}" for v in out["profiles"]["phi"])
        )
    return 0


def _analyse(state, axis, bins, slabs, bounds) -> dict:
    from openmm_gran.analysis import measures

    net = measures.contact_network(state)
    fr = bool(state.contact_model.law().frictionless)
    _, keep = measures.backbone(net.pairs, state.n, fr)
    if not keep.any():
        raise ValueError("no backbone contact: no orientation distribution")
    return dict(
        orientation=orientation_distribution(net.normal[keep], axis, bins),
        profiles=slab_profiles(state, axis, slabs, bounds),
    )


if __name__ == "__main__":
    import sys

    sys.exit(main())
