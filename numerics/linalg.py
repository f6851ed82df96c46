"""Linear algebra the project needs beyond numpy itself (no scipy dependency)."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["expm"]


def expm(a: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring with a 20-term Taylor series.

    The matrix is scaled by 2^-s until its infinity norm is at most 0.5, where 20 Taylor terms
    are exact to double precision, then squared s times.
    """
    norm = float(np.max(np.sum(np.abs(a), axis=1))) if a.size else 0.0
    squarings = max(0, int(math.ceil(math.log2(norm))) + 1) if norm > 0.5 else 0
    m = a / (2.0 ** squarings)
    result = np.eye(a.shape[0])
    term = np.eye(a.shape[0])
    for k in range(1, 21):
        term = term @ m / k
        result = result + term
    for _ in range(squarings):
        result = result @ result
    return result
