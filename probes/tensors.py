"""Isotropic averages of a tensor of elastic moduli (NumPy only: light to import)."""

from __future__ import annotations

import numpy as np


def isotropic_averages(C: np.ndarray) -> tuple[float, float]:
    """(B, G) of a 6x6 (3D, the contract's definitions) or 3x3 (2D, module doc) C, in the
    unit of C (Pa; N/m in 2D)."""
    C = np.asarray(C)
    if C.shape == (3, 3):
        B = (C[0, 0] + C[1, 1] + 2 * C[0, 1]) / 4.0
        G = (C[0, 0] + C[1, 1] - 2 * C[0, 1] + 4 * C[2, 2]) / 8.0
        return float(B), float(G)
    if C.shape != (6, 6):
        raise ValueError(f"moduli: C must be 6x6 (3D) or 3x3 (2D), got {C.shape}")
    B = (C[0, 0] + C[1, 1] + C[2, 2] + 2 * (C[0, 1] + C[0, 2] + C[1, 2])) / 9.0
    G = (
        C[0, 0]
        + C[1, 1]
        + C[2, 2]
        - C[0, 1]
        - C[0, 2]
        - C[1, 2]
        + 3 * (C[3, 3] + C[4, 4] + C[5, 5])
    ) / 15.0
    return float(B), float(G)
