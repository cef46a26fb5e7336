"""The interface between the engine (neighbour lists, cell controller, files) and the
backends that run the time steps of docs/ENGINE.md.

`Static` holds what does not change during a run, `Dynamics` the full mutable state.
A backend owns a copy of the state while it runs; `push` hands it a state (at start and
after every neighbour-list rebuild), `advance` runs steps, `pull` returns the state.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from openmm_gran.contact.law import PairConstants

if TYPE_CHECKING:  # the annotations only
    from openmm_gran.contact.law import ContactLaw
    from openmm_gran.state.state import ContactModel

#: the rolling and twisting history of the pairs, in ``Dynamics.extras`` (only with rolling
#: or twisting resistance): rolling displacement (P, 3) m, twist angle (P,) rad
ROLLING_KEY, TWIST_KEY = "rolling_displacement", "twist_angle"


@dataclass
class Static:
    """Run constants: grains (N,), contact model, time step (s)."""

    radius: np.ndarray
    mass: np.ndarray
    inertia: np.ndarray
    fixed: np.ndarray  # bool (N,)
    material: np.ndarray  # int (N,)
    materials: object  # openmm_gran.state.state.Materials
    friction: float
    damping_ratio: float
    tangential: str  # "mindlin" | "none"
    dt: float
    skin: float  # neighbour-list skin (m)
    #: the other parameters of the contact model (cohesion, tangential_ratio ...): a
    #: ContactModel whose friction, damping_ratio and tangential are overridden by the
    #: fields above (which Simulation.set_friction changes); None = defaults
    model: object = None
    #: gravity and walls (openmm_gran.engine.walls.WallStatic), None: neither
    walls: object = None

    def contact_model(self) -> ContactModel:
        """The ContactModel of the run (the three fields above win)."""
        from openmm_gran.state.state import ContactModel

        base = self.model if self.model is not None else ContactModel()
        return dataclasses.replace(
            base,
            friction=float(self.friction),
            damping_ratio=float(self.damping_ratio),
            tangential=self.tangential,
        )

    def law(self) -> ContactLaw:
        """The composed ContactLaw of the run (openmm_gran.contact); built once per set of
        parameters (backends ask for it at every chunk)."""
        model = self.contact_model()
        key = dataclasses.astuple(model)
        cached = self.__dict__.get("_law_cache")
        if cached is None or cached[0] != key:
            cached = (key, model.law())
            self.__dict__["_law_cache"] = cached
        return cached[1]


@dataclass
class Dynamics:
    """Mutable state: grains (N, 3), cell lengths (3,), candidate pairs (P,).

    x: real positions (m, unwrapped); v: fluctuating velocities (m/s); w: angular
    velocities (rad/s); force, torque: last evaluation (N, N m); lengths: cell (m);
    pi, pj, img: candidate pairs (branch vector x[pj] + img∘L - x[pi]); fc: contact force
    by i on j at the last step (N); rb: branch vector at the last step (m);
    consts: PairConstants of the pairs; build_x, build_lengths: positions and cell at the
    last neighbour-list build (for the validity criterion).
    """

    x: np.ndarray
    v: np.ndarray
    w: np.ndarray
    force: np.ndarray
    torque: np.ndarray
    lengths: np.ndarray
    pi: np.ndarray
    pj: np.ndarray
    img: np.ndarray
    fc: np.ndarray
    rb: np.ndarray
    consts: PairConstants
    build_x: np.ndarray
    build_lengths: np.ndarray
    time: float = 0.0
    step: int = 0
    #: energy book-keeping (J), accumulated by backends that track it
    dissipated: float = 0.0
    cell_work: float = 0.0
    #: True when the first half kick of the next step was already applied (a backend
    #: stopped for a neighbour-list rebuild just before the drift)
    mid_step: bool = False
    extras: dict = field(default_factory=dict)
    #: walls (openmm_gran.engine.walls): positions (W,) m, velocities (W,) m/s, and per (grain,
    #: wall) the force by the wall on the grain at the last step and the branch vector
    #: r = x - position e_axis then (N, W, 3); work of the walls and of gravity (J)
    wall_position: np.ndarray = field(default_factory=lambda: np.zeros(0))
    wall_velocity: np.ndarray = field(default_factory=lambda: np.zeros(0))
    wall_fc: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 3)))
    wall_rb: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 3)))
    wall_work: float = 0.0
    gravity_work: float = 0.0

    def branch_vectors(self) -> np.ndarray:
        """(Nc, 3) branch vectors r = x_j + image∘L - x_i of the contact list (m)."""
        return self.x[self.pj] + self.img * self.lengths - self.x[self.pi]


class Backend:
    """Runs time steps. Subclasses: NumbaBackend (CPU), OpenMMBackend (any OpenMM platform)."""

    name = "abstract"
    precision = "double"
    tracks_energy = False

    def __init__(self, static: Static):
        self.static = static

    def push(self, dyn: Dynamics) -> None:
        raise NotImplementedError

    def advance(self, nsteps: int, strain_rate: np.ndarray) -> tuple[int, bool]:
        """Run up to nsteps with constant strain rates (1/s, per axis, extension positive).

        Returns (steps_done, needs_rebuild): a backend stops early, at a step boundary
        where the state is consistent, when the neighbour list would become invalid; the
        engine then rebuilds and pushes the state again.
        """
        raise NotImplementedError

    def pull(self) -> Dynamics:
        raise NotImplementedError

    def step_count(self) -> int:
        """The state's step count (``Dynamics.step``), without a pull where the backend
        keeps it itself (the engine's run loop asks before and after every chunk)."""
        return int(self.pull().step)

    def mid_step(self) -> bool:
        """Whether the state stands in the middle of a step (``Dynamics.mid_step``: a stop
        for a list rebuild between the two half kicks). A backend that knows it without
        copying its state out answers without a pull (the engine asks after every chunk)."""
        return bool(self.pull().mid_step)

    def set_wall_velocities(self, velocity: np.ndarray) -> None:
        """Velocities (W,) of the walls for the next chunks (the engine's wall servo)."""
        d = self.pull()
        d.wall_velocity = np.array(velocity, float)
        self.push(d)
