"""Rolling resistance: the place for a rolling/twisting sub-model.

Only ``none`` exists today. docs/ARCHITECTURE.md ("Adding a sub-model") walks through adding
an elastic-plastic rolling spring (torque -K_R theta_roll capped at mu_R R~ F_N, as in the
cohesive packings of [Roux-lectures-1] and LAMMPS' ``rolling sds``): its history, its
formulas, the torque term in the kernels, and its K_R rows in the rigidity matrix.

Its infinite limit (rotations blocked) was measured for the loose state L
(`bench/l_dry_floor.py`, README "Loose state L"): blocked in the wet stages it keeps the wet
packing at Φ ≈ 0.53, but the final dry equilibrium brings it back to Φ ≈ 0.578, so a rolling
resistance of the wet stages does not make L looser.
"""
from __future__ import annotations

from dataclasses import dataclass

from .base import SubModel


@dataclass
class NoRolling(SubModel):
    name: str = "none"


ROLLING = {"none": NoRolling}
