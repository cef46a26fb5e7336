"""Loadings of the periodic cell and the stress servo (a barostat-like controller).

Each axis α of the orthorhombic cell is driven either at a prescribed strain rate or to a
prescribed principal stress. Conventions, as in soil mechanics and the reference studies:
strains and strain rates are positive in *compression* (relative length reduction), stresses
are positive in compression (Pa). Internally the backends use ė = dL/(L dt) (extension
positive): ė = -ε̇.

Stress servo (acts between chunks of steps, see docs/ENGINE.md):

    ε̇_α = clip((σ*_α - σ_αα) / (M_α τ_α) + I_α, -ε̇_max, +ε̇_max),
    I_α += (σ*_α - σ_αα) / (M_α τ_α) Δt / (4 τ_α)   (integral term, no wind-up)

M_α is the affine (Voigt) estimate of the modulus M_α = (1/V) Σ_c K_N (n_α r_α)², an upper
bound of the true stiffness, so that the servo never overshoots; τ_α = `relaxation` times the
time a P wave takes to cross the cell (L_α / sqrt(M_α/ρΦ)), and at least two chunks.
The strain rate is bounded by the inertial number: ε̇_max = I_max / sqrt(m/(a σ*)) with m,
a the mean grain mass and diameter (Eq. 4 of [Roux-review]), and by twice the largest
prescribed strain rate of the other axes when that is larger (so that the stress-controlled
axes can follow a strain-driven one, dilatancy included).

In 2D (disks, a cell of 2 axes) the same formulas hold with the cell area for V, stresses
and moduli in N/m, ρΦ an areal density (kg/m²) and ε̇_max = I_max / sqrt(m/σ*) (the 2D
inertial number I = ε̇ sqrt(m/P), m the disk mass, P in N/m): a Loading then has 2 axes
(`Loading.biaxial`, or ``dimension=2`` in the named loadings).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # the annotations only
    from collections.abc import Iterable


@dataclass(frozen=True)
class AxisControl:
    """Control of one axis: kind "strain_rate" (1/s, compression positive) or "stress"
    (target principal stress, Pa, compression positive)."""

    kind: str
    value: float

    def __post_init__(self):
        if self.kind not in ("strain_rate", "stress"):
            raise ValueError(
                f"axis control kind must be 'strain_rate' or 'stress', got {self.kind!r}"
            )
        if not np.isfinite(self.value):
            raise ValueError(f"axis control value must be finite, got {self.value}")
        if self.kind == "stress" and self.value <= 0:
            raise ValueError(
                f"target stress must be > 0 Pa (no tension in a granular sample), got {self.value}"
            )


@dataclass(frozen=True)
class Loading:
    """A loading of the cell: one AxisControl per axis, and the servo parameters.

    max_inertial_number bounds the strain rate of stress-controlled axes;
    relaxation sets the servo's time constant in P-wave crossing times (dimensionless);
    homothetic: the stress-controlled axes share one strain rate and one integral term, the
    means of theirs (a homothetic deformation servo-controlled to the mean of their
    targets: the servo never shears the sample; `stress_error` is then that of the mean
    stress). Default False: each stress axis to its own target.
    """

    axes: tuple = field(default_factory=lambda: (AxisControl("strain_rate", 0.0),) * 3)
    max_inertial_number: float = 1e-3
    relaxation: float = 2.0
    #: one strain rate for all the stress axes, servo-controlled to their mean target
    homothetic: bool = False
    #: constant mean stress (Pa; N/m in 2D) of `Loading.constant_pressure`: when set, the
    #: targets of the stress axes follow the strained axes (stress_targets); None: the
    #: targets are the axes' values
    mean_stress: float | None = None

    def __post_init__(self):
        if len(self.axes) not in (2, 3):
            raise ValueError(f"a Loading has 3 axes (2 for a 2D cell), got {len(self.axes)}")
        if self.mean_stress is not None:
            if not (np.isfinite(self.mean_stress) and self.mean_stress > 0):
                raise ValueError(f"mean stress must be > 0, got {self.mean_stress}")
            if not any(a.kind == "stress" for a in self.axes):
                raise ValueError("a constant mean stress needs a stress-controlled axis")

    @property
    def dimension(self) -> int:
        """Number of axes: 3, or 2 for a 2D cell."""
        return len(self.axes)

    # ------------------------------------------------------------ named loadings
    @classmethod
    def fixed(cls, dimension: int = 3) -> Loading:
        """Cell held fixed (the loading of `gran run`)."""
        return cls((AxisControl("strain_rate", 0.0),) * _dim(dimension))

    @classmethod
    def isotropic(
        cls, pressure: float, max_inertial_number: float = 1e-3, dimension: int = 3
    ) -> Loading:
        """Isotropic compression or decompression to `pressure` (Pa; N/m in 2D) on all
        axes."""
        return cls((AxisControl("stress", pressure),) * _dim(dimension), max_inertial_number)

    @classmethod
    def oedometric(cls, axial_strain_rate: float, axis: int = 2, dimension: int = 3) -> Loading:
        """One axis strained at `axial_strain_rate` (1/s, compression positive; negative
        unloads), the others fixed."""
        axes = [AxisControl("strain_rate", 0.0)] * _dim(dimension)
        axes[axis] = AxisControl("strain_rate", axial_strain_rate)
        return cls(tuple(axes))

    @classmethod
    def biaxial(
        cls,
        lateral_stress: float,
        axial_strain_rate: float,
        axis: int = 1,
        max_inertial_number: float = 1e-3,
    ) -> Loading:
        """2D biaxial test: axis `axis` (default 1, "axis 2" of [Roux-review] Sect. 6)
        strained at `axial_strain_rate` (1/s, compression positive), the other axis
        servo-controlled to `lateral_stress` (N/m)."""
        axes = [AxisControl("stress", lateral_stress)] * 2
        axes[axis] = AxisControl("strain_rate", axial_strain_rate)
        return cls(tuple(axes), max_inertial_number)

    @classmethod
    def triaxial(
        cls,
        lateral_stress: float,
        axial_strain_rate: float,
        axis: int = 2,
        max_inertial_number: float = 1e-3,
    ) -> Loading:
        """Axis `axis` strained at `axial_strain_rate` (1/s, compression positive), the other
        two servo-controlled to `lateral_stress` (Pa, compression positive)."""
        axes = [AxisControl("stress", lateral_stress)] * 3
        axes[axis] = AxisControl("strain_rate", axial_strain_rate)
        return cls(tuple(axes), max_inertial_number)

    @classmethod
    def constant_pressure(
        cls,
        mean_stress: float,
        axial_strain_rate: float,
        axis: int = 2,
        max_inertial_number: float = 1e-3,
        dimension: int = 3,
    ) -> Loading:
        """Axis `axis` strained at `axial_strain_rate` (1/s, compression positive), the
        other axes servo-controlled to equal stresses such that the mean stress
        p = tr σ / d stays at `mean_stress` (Pa; N/m in 2D): their common target is
        (d p - σ_axial)/(d - 1), with σ_axial measured at each servo action (the
        constant-pressure path of [LaRagione2024] Sect. 2). Same servo and bound as the
        other loadings (ε̇_max from `mean_stress`), plus a feed-forward term on the stress
        axes: the isochoric rate -Σ ε̇_strained/(number of stress axes), that holds p for
        an isotropic elastic sample (the PI terms take up dilatancy and anisotropy)."""
        d = _dim(dimension)
        axes = [AxisControl("stress", mean_stress)] * d
        axes[axis] = AxisControl("strain_rate", axial_strain_rate)
        return cls(tuple(axes), max_inertial_number, mean_stress=float(mean_stress))

    def stress_targets(self, stress_diag: np.ndarray) -> np.ndarray:
        """The targets (Pa) of the stress axes for the measured normal stresses
        `stress_diag`, NaN on strain-rate axes: `targets`, or with a `mean_stress` the
        common value (d p - Σ σ_strained)/(number of stress axes) that holds tr σ/d = p."""
        t = self.targets
        if self.mean_stress is None:
            return t
        ax = self.stress_axes
        sig = np.asarray(stress_diag, float)[: len(self.axes)]
        t[ax] = (len(self.axes) * self.mean_stress - float(np.sum(sig[~ax]))) / ax.sum()
        return t

    @classmethod
    def mixed(
        cls, controls: Iterable[AxisControl | tuple[str, float]], max_inertial_number: float = 1e-3
    ) -> Loading:
        """Per-axis controls, e.g. [("stress", 1e5), ("strain_rate", 0.0), ("stress", 2e5)]:
        target stresses in Pa (N/m in 2D), strain rates in 1/s, both compression positive
        (`AxisControl`)."""
        return cls(
            tuple(c if isinstance(c, AxisControl) else AxisControl(*c) for c in controls),
            max_inertial_number,
        )

    # ------------------------------------------------------------ servo
    @property
    def stress_axes(self) -> np.ndarray:
        """(3,) bool: the axes under a target stress (the others under a strain rate)."""
        return np.array([a.kind == "stress" for a in self.axes])

    @property
    def targets(self) -> np.ndarray:
        """Target stresses (Pa) with NaN on strain-rate axes."""
        return np.array([a.value if a.kind == "stress" else np.nan for a in self.axes])

    def max_strain_rate(
        self, stress_scale: float, mean_mass: float, mean_diameter: float, dimension: int = 3
    ) -> float:
        """ε̇_max = I_max / sqrt(m/(a^(d-2) σ)) (1/s): sqrt(m/(aσ)) in 3D, sqrt(m/σ) in 2D
        (σ in N/m)."""
        scale = mean_diameter ** (int(dimension) - 2)
        return self.max_inertial_number / np.sqrt(mean_mass / (scale * stress_scale))

    def compression_rates(
        self,
        stress_diag: np.ndarray,
        modulus: np.ndarray,
        lengths: np.ndarray,
        density: float,
        chunk_time: float,
        mean_mass: float,
        mean_diameter: float,
        integral: np.ndarray | None = None,
        dimension: int = 3,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Compression strain rates (1/s) for the next chunk, and the new integral term.

        stress_diag: measured σ_αα (Pa); modulus: affine modulus estimates M_α (Pa);
        lengths: cell (m); density: ρΦ of the sample (kg/m^3); chunk_time: seconds between
        two servo actions; integral: the servo's integral term (1/s, per axis) from the
        last call (None: zero); dimension: 3, or 2 (stresses and moduli in N/m, density
        in kg/m^2, arrays of 2 axes). Proportional-integral law:
        ε̇ = clip(e/(Mτ) + I, ±ε̇_max) with e = σ* - σ and I += e/(Mτ) Δt/(4τ), clipped at
        ±ε̇_max (no wind-up); the integral removes the lag that a proportional servo keeps
        while the sample dilates or contracts at a steady rate. ``homothetic``: the stress
        axes then get the means of these rates and integrals (class doc).
        """
        k = len(self.axes)
        rates = np.zeros(k)
        integral = np.zeros(k) if integral is None else np.array(integral, float)
        driven = max([abs(c.value) for c in self.axes if c.kind == "strain_rate"], default=0.0)
        goal = self.stress_targets(stress_diag) if self.mean_stress is not None else None
        if goal is not None:
            # constant mean stress: feed forward the isochoric rate (dp = 0 of an isotropic
            # elastic medium), the PI terms correcting for dilatancy and anisotropy
            sa = self.stress_axes
            feed = -sum(c.value for c in self.axes if c.kind == "strain_rate") / sa.sum()
        for a, ctl in enumerate(self.axes):
            if ctl.kind == "strain_rate":
                rates[a] = ctl.value
                integral[a] = 0.0
                continue
            # stress axes must be able to follow the strained ones (dilatancy)
            emax = max(
                self.max_strain_rate(ctl.value, mean_mass, mean_diameter, dimension), 2 * driven
            )
            err = (ctl.value if goal is None else goal[a]) - stress_diag[a]
            if modulus[a] <= 0:
                rates[a] = np.sign(err) * emax
                integral[a] = 0.0
                continue
            crossing = lengths[a] / np.sqrt(modulus[a] / density)
            # never faster than two servo actions, whatever the relaxation (stability)
            tau = max(self.relaxation * crossing, 2.0 * chunk_time)
            prop = err / (modulus[a] * tau)
            integral[a] = np.clip(integral[a] + prop * chunk_time / (4 * tau), -emax, emax)
            rates[a] = np.clip(prop + integral[a] + (0.0 if goal is None else feed), -emax, emax)
        if self.homothetic:
            sa = self.stress_axes
            rates[sa], integral[sa] = np.mean(rates[sa]), np.mean(integral[sa])
        return rates, integral

    def stress_error(self, stress_diag: np.ndarray) -> float:
        """Largest relative error (-) of the measured σ_αα (Pa) on the stress axes, or of
        their mean when `homothetic` (0 without stress axes)."""
        ax = self.stress_axes
        if not ax.any():
            return 0.0
        sig = np.asarray(stress_diag, float)[: len(self.axes)]
        t = self.stress_targets(sig)
        if self.homothetic:
            return float(abs(np.mean(sig[ax]) - np.mean(t[ax])) / np.mean(t[ax]))
        return float(np.max(np.abs(sig[ax] - t[ax]) / t[ax]))


def _dim(dimension) -> int:
    if dimension not in (2, 3):
        raise ValueError(f"dimension must be 2 or 3, got {dimension!r}")
    return int(dimension)
