"""In-memory description of a packing: the `State` dataclass.

Conventions (SI throughout):

* positions in m (any periodic image; the engine wraps), velocities in m/s, angular
  velocities in rad/s, radii in m;
* the cell is orthorhombic: ``cell`` is the (3, 3) matrix whose rows are the cell vectors
  (diagonal, lengths L1, L2, L3 in m); the design keeps the full matrix so that a triclinic
  cell can be added without changing the file format;
* contacts are listed by pairs ``i < j`` with ``image``, the periodic image of j relative
  to i: the branch vector is ``r_ij = x_j + image @ cell - x_i``;
* ``tangential_force`` is the tangential part of the force exerted by i on j (N);
* stresses are positive in compression (Pa).

The file format (``openmm-gran/state`` version 1) is read and written by
:mod:`openmm_gran.io`; this module only holds and validates the data.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

TANGENTIAL_MODELS = ("mindlin", "linear", "none")
COHESION_MODELS = ("none", "capillary")


class StateError(ValueError):
    """A state is malformed: the message names the field and the problem."""


@dataclass
class ContactModel:
    """Parameters of the contact law shared by all contacts (the file's ``/contact_model``).

    The sub-models and their formulas are in :mod:`openmm_gran.models`; ``law()`` composes
    them into the `ContactLaw` that answers "frictionless / sliding / cohesive" for everyone.

    friction: Coulomb coefficient mu (-); damping_ratio: normal viscous damping as a fraction
    of the critical damping of the instantaneous normal stiffness (-) (give a coefficient of
    restitution with `ContactModel.with_restitution`); tangential: "mindlin" (K_T = 4G*/E*
    K_N, rescaled on unloading), "linear" (K_T = tangential_ratio K_N, no rescale) or "none"
    (frictionless, central forces); tangential_ratio: K_T/K_N of "linear" (-, 0: Mindlin's
    value 4G*/E*); cohesion: "none" or "capillary" (pendular bridges) with surface_tension (N/m),
    contact_angle (rad) and bridge_volume (m^3).
    """

    friction: float = 0.3
    damping_ratio: float = 0.0
    tangential: str = "mindlin"
    cohesion: str = "none"
    surface_tension: float = 0.0
    contact_angle: float = 0.0
    bridge_volume: float = 0.0
    tangential_ratio: float = 0.0

    @classmethod
    def with_restitution(cls, restitution: float, **kw) -> "ContactModel":
        """A model whose damping ratio gives binary Hertz collisions the coefficient of
        restitution ``restitution`` (0 < e <= 1, velocity independent)."""
        from .models.damping import damping_ratio_from_restitution
        return cls(damping_ratio=damping_ratio_from_restitution(restitution), **kw)

    @property
    def restitution(self) -> float:
        """Coefficient of restitution of a binary collision with this damping ratio."""
        from .models.damping import restitution_coefficient
        return restitution_coefficient(float(self.damping_ratio))

    def law(self):
        """The composed `openmm_gran.models.ContactLaw`."""
        from .models.law import ContactLaw
        return ContactLaw(self)

    def validate(self) -> None:
        if not np.isfinite(self.friction) or self.friction < 0:
            raise StateError(f"contact_model.friction must be >= 0, got {self.friction}")
        if not np.isfinite(self.damping_ratio) or self.damping_ratio < 0:
            raise StateError(
                f"contact_model.damping_ratio must be >= 0, got {self.damping_ratio}")
        if self.tangential not in TANGENTIAL_MODELS:
            raise StateError(
                f"contact_model.tangential must be one of {TANGENTIAL_MODELS}, "
                f"got {self.tangential!r}")
        if self.cohesion not in COHESION_MODELS:
            raise StateError(f"contact_model.cohesion must be one of {COHESION_MODELS}, "
                             f"got {self.cohesion!r}")
        if not (np.isfinite(self.tangential_ratio) and self.tangential_ratio >= 0):
            raise StateError("contact_model.tangential_ratio must be > 0 (or 0 for "
                             f"Mindlin's value), got {self.tangential_ratio}")
        if self.cohesion == "capillary":
            if not (np.isfinite(self.surface_tension) and self.surface_tension > 0):
                raise StateError("contact_model.surface_tension must be > 0 N/m with "
                                 f"capillary cohesion, got {self.surface_tension}")
            if not (np.isfinite(self.bridge_volume) and self.bridge_volume > 0):
                raise StateError("contact_model.bridge_volume must be > 0 m^3 with "
                                 f"capillary cohesion, got {self.bridge_volume}")
            if not (0 <= self.contact_angle < np.pi / 2):
                raise StateError("contact_model.contact_angle must lie in [0, pi/2) rad "
                                 f"(wetting liquid), got {self.contact_angle}")


@dataclass
class Materials:
    """Elastic and mass properties, one row per material (Pa, -, kg/m^3)."""

    young_modulus: np.ndarray
    poisson_ratio: np.ndarray
    density: np.ndarray

    @classmethod
    def glass(cls) -> "Materials":
        """Glass beads of the reference studies: E = 70 GPa, nu = 0.3, 2500 kg/m^3."""
        return cls(np.array([70e9]), np.array([0.3]), np.array([2500.0]))


@dataclass
class Contacts:
    """Contact history: pairs (Nc, 2) with i < j, image (Nc, 3), tangential_force (Nc, 3) N."""

    pairs: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.int64))
    image: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.int64))
    tangential_force: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    def __len__(self) -> int:
        return len(self.pairs)


@dataclass
class State:
    """A packing: grains, materials, periodic cell, contact model and contact history."""

    radius: np.ndarray
    position: np.ndarray
    cell: np.ndarray
    materials: Materials = field(default_factory=Materials.glass)
    velocity: np.ndarray | None = None
    angular_velocity: np.ndarray | None = None
    material: np.ndarray | None = None
    fixed: np.ndarray | None = None
    contact_model: ContactModel = field(default_factory=ContactModel)
    contacts: Contacts = field(default_factory=Contacts)
    time: float = 0.0
    step: int = 0
    #: measured quantities written alongside (e.g. "cell/stress"); never required
    extras: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(np.atleast_1d(self.radius))
        self.radius = np.asarray(self.radius, dtype=np.float64).reshape(-1)
        self.position = np.asarray(self.position, dtype=np.float64)
        self.cell = np.asarray(self.cell, dtype=np.float64)
        if self.velocity is None:
            self.velocity = np.zeros((n, 3))
        if self.angular_velocity is None:
            self.angular_velocity = np.zeros((n, 3))
        if self.material is None:
            self.material = np.zeros(n, dtype=np.int64)
        if self.fixed is None:
            self.fixed = np.zeros(n, dtype=bool)
        self.velocity = np.asarray(self.velocity, dtype=np.float64)
        self.angular_velocity = np.asarray(self.angular_velocity, dtype=np.float64)
        self.material = np.asarray(self.material, dtype=np.int64).reshape(-1)
        self.fixed = np.asarray(self.fixed, dtype=bool).reshape(-1)

    # ------------------------------------------------------------------ derived
    @property
    def n(self) -> int:
        return len(self.radius)

    @property
    def lengths(self) -> np.ndarray:
        """Cell lengths L1, L2, L3 (m) of the orthorhombic cell."""
        return np.diag(self.cell).copy()

    @property
    def volume(self) -> float:
        return float(abs(np.linalg.det(self.cell)))

    @property
    def grain_density(self) -> np.ndarray:
        return self.materials.density[self.material]

    @property
    def mass(self) -> np.ndarray:
        """Grain masses (kg)."""
        return self.grain_density * (4.0 / 3.0) * np.pi * self.radius ** 3

    @property
    def inertia(self) -> np.ndarray:
        """Moments of inertia (2/5) m R^2 (kg m^2)."""
        return 0.4 * self.mass * self.radius ** 2

    @property
    def solid_fraction(self) -> float:
        return float((4.0 / 3.0) * np.pi * np.sum(self.radius ** 3) / self.volume)

    def copy(self) -> "State":
        return dataclasses.replace(
            self,
            radius=self.radius.copy(), position=self.position.copy(), cell=self.cell.copy(),
            materials=Materials(self.materials.young_modulus.copy(),
                                self.materials.poisson_ratio.copy(),
                                self.materials.density.copy()),
            velocity=self.velocity.copy(), angular_velocity=self.angular_velocity.copy(),
            material=self.material.copy(), fixed=self.fixed.copy(),
            contact_model=dataclasses.replace(self.contact_model),
            contacts=Contacts(self.contacts.pairs.copy(), self.contacts.image.copy(),
                              self.contacts.tangential_force.copy()),
            extras=dict(self.extras))

    # --------------------------------------------------------------- validation
    def validate(self, max_overlap_fraction: float = 0.1) -> None:
        """Raise StateError naming the first problem found.

        Checks shapes, finiteness, positive radii, material indices and properties, an
        orthorhombic cell with positive lengths, the contact arrays, and that no two grains
        overlap by more than ``max_overlap_fraction`` of the smaller radius (far beyond the
        elastic range of the Hertz law).
        """
        n = self.n
        if n == 0:
            raise StateError("grains/radius is empty: a state needs at least one grain")
        _check_array("grains/position", self.position, (n, 3))
        _check_array("grains/velocity", self.velocity, (n, 3))
        _check_array("grains/angular_velocity", self.angular_velocity, (n, 3))
        _check_array("grains/radius", self.radius, (n,))
        if np.any(self.radius <= 0):
            k = int(np.argmax(self.radius <= 0))
            raise StateError(f"grains/radius must be > 0: grain {k} has radius {self.radius[k]}")
        if self.material.shape != (n,):
            raise StateError(f"grains/material has shape {self.material.shape}, expected ({n},)")
        if self.fixed.shape != (n,):
            raise StateError(f"grains/fixed has shape {self.fixed.shape}, expected ({n},)")
        m = len(self.materials.young_modulus)
        for name in ("young_modulus", "poisson_ratio", "density"):
            _check_array(f"materials/{name}", getattr(self.materials, name), (m,))
        if np.any(self.materials.young_modulus <= 0):
            raise StateError("materials/young_modulus must be > 0 Pa")
        if np.any(self.materials.density <= 0):
            raise StateError("materials/density must be > 0 kg/m^3")
        nu = self.materials.poisson_ratio
        if np.any(nu <= -1) or np.any(nu >= 0.5):
            raise StateError(f"materials/poisson_ratio must lie in (-1, 0.5), got {nu}")
        if n and (self.material.min() < 0 or self.material.max() >= m):
            raise StateError(
                f"grains/material refers to rows outside /materials (0..{m - 1}): "
                f"{self.material.min()}..{self.material.max()}")
        _check_array("cell/matrix", self.cell, (3, 3))
        if np.any(np.abs(self.cell - np.diag(np.diag(self.cell))) > 0):
            raise StateError("cell/matrix must be diagonal (orthorhombic cells only for now)")
        if np.any(np.diag(self.cell) <= 0):
            raise StateError(f"cell/matrix has non-positive lengths {np.diag(self.cell)}")
        if np.any(2 * self.radius.max() >= np.diag(self.cell)):
            raise StateError("the cell is smaller than one grain diameter along some axis")
        self.contact_model.validate()
        c = self.contacts
        nc = len(c.pairs)
        _check_array("contacts/pairs", c.pairs, (nc, 2), finite=False)
        _check_array("contacts/image", c.image, (nc, 3), finite=False)
        _check_array("contacts/tangential_force", c.tangential_force, (nc, 3))
        if nc and (c.pairs.min() < 0 or c.pairs.max() >= n):
            raise StateError("contacts/pairs refers to grains that do not exist")
        if nc and np.any(c.pairs[:, 0] >= c.pairs[:, 1]):
            raise StateError("contacts/pairs must have i < j in every row")
        self.check_overlaps(max_overlap_fraction)

    def check_overlaps(self, max_overlap_fraction: float = 0.1) -> None:
        from .neighbors import find_pairs  # local import: neighbors depends on numpy only

        i, j, img, dist = find_pairs(self.position, self.radius, self.lengths, 0.0)
        if len(i) == 0:
            return
        h = self.radius[i] + self.radius[j] - dist
        rel = h / np.minimum(self.radius[i], self.radius[j])
        k = int(np.argmax(rel))
        if rel[k] > max_overlap_fraction:
            raise StateError(
                f"grains {i[k]} and {j[k]} overlap by {rel[k]:.3g} of the smaller radius "
                f"(more than {max_overlap_fraction:g}): far beyond the elastic range of "
                f"the Hertz law")


def _check_array(name: str, a: np.ndarray, shape: tuple, finite: bool = True) -> None:
    a = np.asarray(a)
    if a.shape != tuple(shape):
        raise StateError(f"{name} has shape {a.shape}, expected {tuple(shape)}")
    if finite and a.size and not np.all(np.isfinite(a)):
        bad = ~np.isfinite(a.reshape(a.shape[0], -1) if a.ndim else a.reshape(1, 1))
        k = int(np.argmax(bad.any(axis=-1)))
        what = "NaN" if np.isnan(a.reshape(bad.shape)[k][bad[k]]).any() else "infinite"
        raise StateError(f"{name} contains {what} values (first at row {k})")
