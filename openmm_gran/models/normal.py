"""Normal elastic force: Hertz (the only normal model of the 3D studies).

F_N = k_H h^(3/2), K_N = dF_N/dh = (3/2) k_H h^(1/2), elastic energy (2/5) k_H h^(5/2),
k_H = (4/3) E* sqrt(R*) [Roux-review, Eq. 1; Johnson 1985]. h > 0 in contact (m).
"""
from __future__ import annotations

from dataclasses import dataclass, field

from .base import SubModel


@dataclass
class Hertz(SubModel):
    name: str = "hertz"
    parameters: dict = field(default_factory=lambda: {
        "materials": ("Pa, -", "E, nu of the grains give E* and k_H")})
    formulas: dict = field(default_factory=lambda: {
        "force": "kh*h*sqrt(h)",
        "stiffness": "1.5*kh*sqrt(h)",
        "energy": "0.4*kh*h*h*sqrt(h)",
    })
    stiffness: str = "K_N = (3/2) k_H h^(1/2) on the normal rows of G"
