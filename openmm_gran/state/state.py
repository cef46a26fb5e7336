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

Two dimensions (``dimension = 2``, disks; docs/FORMATS.md section 5): position and
velocity (N, 2), angular_velocity (N,) (rad/s about the normal to the plane), cell (2, 2),
contacts image (Nc, 2) and tangential_force (Nc, 2). Masses per disk m = rho_a pi R^2 (kg)
from an areal density rho_a (kg/m^2, ``materials.density``), moments of inertia m R^2/2;
the cell "volume" is its area (m^2) and stresses are forces per unit length (N/m). The
engine runs a 2D state as the planar case of the 3D one (:mod:`openmm_gran.state.planar`).

The file format (``openmm-gran/state`` version 1) is read and written by
:mod:`openmm_gran.files.state_file`; this module only holds and validates the data.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from openmm_gran.contact.cohesion import COHESION
from openmm_gran.contact.normal import NORMAL
from openmm_gran.contact.tangential import TANGENTIAL
from openmm_gran.errors import StateError  # noqa: F401 (the error of bad input, here since v0.1)

if TYPE_CHECKING:  # the annotations only
    from typing import Any

    from openmm_gran.contact.law import ContactLaw

NORMAL_MODELS = tuple(NORMAL)
TANGENTIAL_MODELS = tuple(TANGENTIAL)
COHESION_MODELS = tuple(COHESION)


@dataclass
class ContactModel:
    """Parameters of the contact law shared by all contacts (the file's ``/contact_model``).

    The sub-models and their formulas are in :mod:`openmm_gran.contact`; ``law()`` composes
    them into the `ContactLaw` that answers "frictionless / sliding / cohesive" for everyone.

    friction: Coulomb coefficient mu (-); damping_ratio: normal viscous damping as a fraction
    of the critical damping of the instantaneous normal stiffness (-) (give a coefficient of
    restitution with `ContactModel.with_restitution`); tangential: "mindlin" (K_T = 4G*/E*
    K_N, rescaled on unloading), "linear" (K_T = tangential_ratio K_N, no rescale) or "none"
    (frictionless, central forces); tangential_ratio: K_T/K_N of "linear" (-, 0: Mindlin's
    value 4G*/E*); cohesion: "none" or "capillary" (pendular bridges) with surface_tension (N/m),
    contact_angle (rad) and bridge_volume (m^3); normal: "hertz" (k_H h^1.5 from E, nu: the
    3D sphere law) or "linear" (F_N = normal_stiffness h, normal_stiffness K_N in N/m: the
    law of the 2D disk studies, see `ContactModel.linear`).
    """

    friction: float = 0.3
    damping_ratio: float = 0.0
    tangential: str = "mindlin"
    cohesion: str = "none"
    surface_tension: float = 0.0
    contact_angle: float = 0.0
    bridge_volume: float = 0.0
    tangential_ratio: float = 0.0
    normal: str = "hertz"
    normal_stiffness: float = 0.0
    #: rolling and twisting resistance (LAMMPS' rolling sds, twisting marshall / sds;
    #: openmm_gran.contact.rolling, .twisting; docs/FORMATS.md)
    rolling: str = "none"
    rolling_stiffness: float = 0.0
    rolling_damping: float = 0.0
    rolling_friction: float = 0.0
    rolling_length: float = 0.0
    twisting: str = "none"
    twisting_stiffness: float = 0.0
    twisting_damping: float = 0.0
    twisting_friction: float = 0.0

    @classmethod
    def with_restitution(cls, restitution: float, **kw: Any) -> ContactModel:
        """A model whose damping ratio gives binary collisions (of its normal sub-model,
        ``normal`` in ``kw``, default Hertz) the coefficient of restitution
        ``restitution`` (0 < e <= 1, velocity independent)."""
        from openmm_gran.contact.damping import damping_ratio_from_restitution

        normal = kw.get("normal", cls.normal)
        return cls(damping_ratio=damping_ratio_from_restitution(restitution, normal), **kw)

    @classmethod
    def linear(
        cls,
        normal_stiffness: float,
        friction: float = 0.3,
        tangential_ratio: float | None = None,
        damping_ratio: float | None = None,
        **kw: Any,
    ) -> ContactModel:
        """The linear law of the 2D disk studies of [Roux-review] Sect. 6 (valid in 3D too):
        F_N = K_N h with K_N = ``normal_stiffness`` (N/m; the stiffness number is
        kappa = K_N/P in 2D, P in N/m), K_T = tangential_ratio K_N (tangential "linear",
        Coulomb friction mu = ``friction``; mu = 0 is frictionless), viscous normal damping
        ``damping_ratio`` (fraction of critical).

        Defaults (the references give kappa = 1e5, 1e4, 1e3 but neither K_T/K_N nor the
        damping of the 2D law): tangential_ratio = `DISK_TANGENTIAL_RATIO`, the K_T/K_N of
        the 3D glass-bead studies, 2(1-nu)/(2-nu) at nu = 0.3, so that 2D and 3D samples
        differ by their dimension, not their contact stiffness ratio; damping_ratio =
        `DISK_DAMPING_RATIO` = 0.5, the value the 3D protocols use (protocols.common),
        [Roux-lectures-1]: damping "often large in numerical practice" and without
        influence on the quasi-static results."""
        tr = DISK_TANGENTIAL_RATIO if tangential_ratio is None else float(tangential_ratio)
        zeta = DISK_DAMPING_RATIO if damping_ratio is None else float(damping_ratio)
        kw.setdefault("tangential", "linear")
        return cls(
            friction=float(friction),
            damping_ratio=zeta,
            normal="linear",
            normal_stiffness=float(normal_stiffness),
            tangential_ratio=tr,
            **kw,
        )

    @property
    def restitution(self) -> float:
        """Coefficient of restitution of a binary collision with this damping ratio (the
        relation of the normal sub-model: openmm_gran.contact.damping)."""
        from openmm_gran.contact.damping import restitution_function

        return restitution_function(self.normal)(float(self.damping_ratio))

    def law(self) -> ContactLaw:
        """The composed `openmm_gran.contact.ContactLaw`."""
        from openmm_gran.contact.law import ContactLaw

        return ContactLaw(self)

    def validate(self) -> None:
        """Refuse an unknown sub-model or a value its sub-model refuses (StateError naming
        the field): the declarations of :mod:`openmm_gran.contact.registry`."""
        from openmm_gran.contact.registry import refusal

        msg = refusal(self)
        if msg:
            raise StateError(msg)


#: K_T/K_N of the 2D linear law by default: 2(1-nu)/(2-nu) at nu = 0.3, the ratio of the 3D
#: glass-bead studies ([Roux-lectures-1], alpha_T), see `ContactModel.linear`
DISK_TANGENTIAL_RATIO = 2 * (1 - 0.3) / (2 - 0.3)
#: normal damping ratio of the 2D linear law by default (protocols.common.DAMPING of 3D)
DISK_DAMPING_RATIO = 0.5


@dataclass
class Materials:
    """Elastic and mass properties, one row per material (Pa, -, kg/m^3)."""

    young_modulus: np.ndarray
    poisson_ratio: np.ndarray
    density: np.ndarray

    @classmethod
    def glass(cls) -> Materials:
        """Glass beads of the reference studies: E = 70 GPa, nu = 0.3, 2500 kg/m^3."""
        return cls(np.array([70e9]), np.array([0.3]), np.array([2500.0]))

    @classmethod
    def disks(cls, areal_density: float = 1.0) -> Materials:
        """Disks of a 2D state: areal density rho_a (kg/m^2; default 1, a unit mass scale:
        the 2D studies are stated in the dimensionless kappa, I, mu, zeta, which it does
        not change); E and nu absent (NaN): the 2D law's parameters are in the contact
        model (`ContactModel.linear`)."""
        if not (np.isfinite(areal_density) and areal_density > 0):
            raise StateError(f"areal density must be > 0 kg/m^2, got {areal_density}")
        return cls(np.array([np.nan]), np.array([np.nan]), np.array([float(areal_density)]))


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
    """A packing: grains, materials, periodic cell, contact model and contact history.

    ``dimension`` is 3 (spheres) or 2 (disks in the plane, module docstring); materials
    default to `Materials.glass` in 3D and `Materials.disks` in 2D. As in the state file
    (docs/FORMATS.md): ``radius`` (N,) m; ``position`` (N, d) m, any image; ``cell`` (d, d) m,
    rows the cell vectors (orthorhombic: the diagonal holds the lengths); ``velocity``
    (N, d) m/s; ``angular_velocity`` (N, 3) rad/s ((N,) about the normal to the plane,
    counter-clockwise positive, for disks); ``material`` (N,) row of ``materials``;
    ``fixed`` (N,) bool, never moves; ``time`` s; ``step`` the steps run. A measured stress in
    ``extras`` ("cell/stress", (d, d)) is in Pa (N/m for disks), positive in compression."""

    radius: np.ndarray
    position: np.ndarray
    cell: np.ndarray
    materials: Materials | None = None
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
    #: 3 (spheres) or 2 (disks, see the module docstring)
    dimension: int = 3
    #: gravity and walls (docs/FORMATS.md "Gravity and walls"): acceleration (3,) m/s^2 of
    #: every free grain (None: none), periodic axes (3,) bool (None: all periodic), planar
    #: walls (`openmm_gran.engine.walls.Walls`, None: none)
    gravity: np.ndarray | None = None
    periodic: np.ndarray | None = None
    walls: object = None

    def __post_init__(self) -> None:
        if self.dimension not in (2, 3):
            raise StateError(f"dimension must be 2 or 3, got {self.dimension!r}")
        self.dimension = int(self.dimension)
        d = self.dimension
        n = len(np.atleast_1d(self.radius))
        self.radius = np.asarray(self.radius, dtype=np.float64).reshape(-1)
        self.position = np.asarray(self.position, dtype=np.float64)
        self.cell = np.asarray(self.cell, dtype=np.float64)
        if self.materials is None:
            self.materials = Materials.glass() if d == 3 else Materials.disks()
        if self.velocity is None:
            self.velocity = np.zeros((n, d))
        if self.angular_velocity is None:
            self.angular_velocity = np.zeros((n, 3)) if d == 3 else np.zeros(n)
        if d == 2 and len(self.contacts) == 0 and np.shape(self.contacts.image) == (0, 3):
            self.contacts = Contacts(
                np.zeros((0, 2), np.int64), np.zeros((0, 2), np.int64), np.zeros((0, 2))
            )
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
        """Cell lengths L1, L2, L3 (m) of the orthorhombic cell (L1, L2 in 2D)."""
        return np.diag(self.cell).copy()

    @property
    def volume(self) -> float:
        """Cell volume (m^3), its area (m^2) in 2D."""
        return float(abs(np.linalg.det(self.cell)))

    @property
    def grain_density(self) -> np.ndarray:
        """kg/m^3, or the areal density kg/m^2 in 2D."""
        return self.materials.density[self.material]

    @property
    def mass(self) -> np.ndarray:
        """Grain masses (kg): rho (4/3) pi R^3, or rho_a pi R^2 for disks."""
        if self.dimension == 2:
            return self.grain_density * np.pi * self.radius**2
        return self.grain_density * (4.0 / 3.0) * np.pi * self.radius**3

    @property
    def inertia(self) -> np.ndarray:
        """Moments of inertia (kg m^2): (2/5) m R^2 (spheres), m R^2/2 (disks)."""
        return (0.5 if self.dimension == 2 else 0.4) * self.mass * self.radius**2

    @property
    def gravity_vector(self) -> np.ndarray:
        """(3,) gravity (m/s^2), zeros when the state has none."""
        return np.zeros(3) if self.gravity is None else np.asarray(self.gravity, float)

    @property
    def periodic_axes(self) -> np.ndarray:
        """(3,) bool, the periodic axes (all when the state says nothing; in 2D the third
        entry is that of the embedding, always periodic)."""
        if self.periodic is None:
            return np.ones(3, bool)
        return np.asarray(self.periodic, bool).reshape(-1)

    @property
    def has_walls_or_gravity(self) -> bool:
        return self.walls is not None or self.gravity is not None or self.periodic is not None

    @property
    def solid_fraction(self) -> float:
        """Sum of grain volumes (areas in 2D) over the cell volume (area) (-)."""
        if self.dimension == 2:
            return float(np.pi * np.sum(self.radius**2) / self.volume)
        return float((4.0 / 3.0) * np.pi * np.sum(self.radius**3) / self.volume)

    def copy(self) -> State:
        return dataclasses.replace(
            self,
            radius=self.radius.copy(),
            position=self.position.copy(),
            cell=self.cell.copy(),
            materials=Materials(
                self.materials.young_modulus.copy(),
                self.materials.poisson_ratio.copy(),
                self.materials.density.copy(),
            ),
            velocity=self.velocity.copy(),
            angular_velocity=self.angular_velocity.copy(),
            material=self.material.copy(),
            fixed=self.fixed.copy(),
            contact_model=dataclasses.replace(self.contact_model),
            contacts=Contacts(
                self.contacts.pairs.copy(),
                self.contacts.image.copy(),
                self.contacts.tangential_force.copy(),
            ),
            extras=dict(self.extras),
            dimension=self.dimension,
            gravity=None if self.gravity is None else np.array(self.gravity, float),
            periodic=None if self.periodic is None else np.array(self.periodic, bool),
            walls=None if self.walls is None else self.walls.copy(),
        )

    # --------------------------------------------------------------- validation
    def validate(self, max_overlap_fraction: float = 0.1) -> None:
        """Raise StateError naming the first problem found.

        Checks shapes, finiteness, positive radii, material indices and properties, an
        orthorhombic cell with positive lengths, the contact arrays, and that no two grains
        overlap by more than ``max_overlap_fraction`` (-) of the smaller radius (far beyond
        the elastic range of the Hertz law).
        """
        n = self.n
        d = self.dimension
        where = " (a 2D state)" if d == 2 else ""
        if n == 0:
            raise StateError("grains/radius is empty: a state needs at least one grain")
        _check_array("grains/position", self.position, (n, d), where)
        _check_array("grains/velocity", self.velocity, (n, d), where)
        _check_array(
            "grains/angular_velocity", self.angular_velocity, (n, 3) if d == 3 else (n,), where
        )
        _check_array("grains/radius", self.radius, (n,))
        if np.any(self.radius <= 0):
            k = int(np.argmax(self.radius <= 0))
            raise StateError(f"grains/radius must be > 0: grain {k} has radius {self.radius[k]}")
        if self.material.shape != (n,):
            raise StateError(f"grains/material has shape {self.material.shape}, expected ({n},)")
        if self.fixed.shape != (n,):
            raise StateError(f"grains/fixed has shape {self.fixed.shape}, expected ({n},)")
        m = len(self.materials.density)
        _check_array("materials/density", self.materials.density, (m,))
        for name in ("young_modulus", "poisson_ratio"):
            # 2D: absent (NaN) unless the contact law needs them (checked below)
            _check_array(f"materials/{name}", getattr(self.materials, name), (m,), finite=d == 3)
        E = self.materials.young_modulus
        nu = self.materials.poisson_ratio
        if np.any(E[np.isfinite(E)] <= 0):
            raise StateError("materials/young_modulus must be > 0 Pa")
        if np.any(self.materials.density <= 0):
            raise StateError(
                "materials/density must be > 0 "
                + ("kg/m^2 (areal density of the disks)" if d == 2 else "kg/m^3")
            )
        nuf = nu[np.isfinite(nu)]
        if np.any(nuf <= -1) or np.any(nuf >= 0.5):
            raise StateError(f"materials/poisson_ratio must lie in (-1, 0.5), got {nu}")
        if n and (self.material.min() < 0 or self.material.max() >= m):
            raise StateError(
                f"grains/material refers to rows outside /materials (0..{m - 1}): "
                f"{self.material.min()}..{self.material.max()}"
            )
        _check_array("cell/matrix", self.cell, (d, d), where)
        if np.any(np.abs(self.cell - np.diag(np.diag(self.cell))) > 0):
            raise StateError("cell/matrix must be diagonal (orthorhombic cells only for now)")
        if np.any(np.diag(self.cell) <= 0):
            raise StateError(f"cell/matrix has non-positive lengths {np.diag(self.cell)}")
        if np.any(2 * self.radius.max() >= np.diag(self.cell)):
            raise StateError("the cell is smaller than one grain diameter along some axis")
        self.contact_model.validate()
        if d == 2 and self.contact_model.normal != "linear":
            raise StateError(
                f"contact_model.normal is {self.contact_model.normal!r}: the Hertz law is "
                "that of spheres; 2D disks need normal 'linear' (ContactModel.linear(K_N))"
            )
        law = self.contact_model.law()
        if law.needs_elastic_constants:
            law.check_materials(self.materials)
        c = self.contacts
        nc = len(c.pairs)
        _check_array("contacts/pairs", c.pairs, (nc, 2), finite=False)
        _check_array("contacts/image", c.image, (nc, d), where, finite=False)
        _check_array("contacts/tangential_force", c.tangential_force, (nc, d), where)
        if nc and (c.pairs.min() < 0 or c.pairs.max() >= n):
            raise StateError("contacts/pairs refers to grains that do not exist")
        if nc and np.any(c.pairs[:, 0] >= c.pairs[:, 1]):
            raise StateError("contacts/pairs must have i < j in every row")
        if self.has_walls_or_gravity:
            from openmm_gran.engine.walls import validate_state

            validate_state(self)
        self.check_overlaps(max_overlap_fraction)

    def check_overlaps(self, max_overlap_fraction: float = 0.1) -> None:
        """StateError when two grains overlap by more than ``max_overlap_fraction`` (-) of
        the smaller radius (the last check of :meth:`validate`)."""
        from openmm_gran.engine.neighbors import (
            find_pairs,  # local import: neighbors depends on numpy only
        )
        from openmm_gran.state.planar import embedded_geometry

        x, L = embedded_geometry(self)
        i, j, img, dist = find_pairs(x, self.radius, L, 0.0, periodic=self.periodic)
        if len(i) == 0:
            return
        h = self.radius[i] + self.radius[j] - dist
        rel = h / np.minimum(self.radius[i], self.radius[j])
        k = int(np.argmax(rel))
        if rel[k] > max_overlap_fraction:
            raise StateError(
                f"grains {i[k]} and {j[k]} overlap by {rel[k]:.3g} of the smaller radius "
                f"(more than {max_overlap_fraction:g}): far beyond the elastic range of "
                f"the contact law"
            )


def _check_array(
    name: str, a: np.ndarray, shape: tuple, where: str = "", finite: bool = True
) -> None:
    a = np.asarray(a)
    if a.shape != tuple(shape):
        raise StateError(f"{name} has shape {a.shape}, expected {tuple(shape)}{where}")
    if finite and a.size and not np.all(np.isfinite(a)):
        bad = ~np.isfinite(a.reshape(a.shape[0], -1) if a.ndim else a.reshape(1, 1))
        k = int(np.argmax(bad.any(axis=-1)))
        what = "NaN" if np.isnan(a.reshape(bad.shape)[k][bad[k]]).any() else "infinite"
        raise StateError(f"{name} contains {what} values (first at row {k})")
