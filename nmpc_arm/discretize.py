"""Discretisation of linear models."""

from __future__ import annotations

import numpy as np
from scipy.signal import cont2discrete

from .errors import ParameterError, ShapeError


def bilinear(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Bilinear (Tustin) discretisation of x' = A x + B u with step dt [s] (paper eq. 7).

    Returns (Ad, Bd) such that x[k+1] = Ad x[k] + Bd u[k]. A (n, n), B (n, m).
    Uses scipy.signal.cont2discrete(method='bilinear'); its Bd maps the held input u[k] (the
    trapezoid of u[k] and u[k+1] with u constant over the step).
    """
    A = np.atleast_2d(np.asarray(A, dtype=float))
    B = np.asarray(B, dtype=float)
    if B.ndim == 1:
        B = B.reshape(-1, 1)
    n = A.shape[0]
    if A.shape != (n, n):
        raise ShapeError("A", A.shape, "(n, n)")
    if B.shape[0] != n:
        raise ShapeError("B", B.shape, f"({n}, m)")
    if not (np.isfinite(dt) and dt > 0):
        raise ParameterError("dt", dt, "> 0 s", "bilinear")
    m = B.shape[1]
    Ad, Bd, _, _, _ = cont2discrete((A, B, np.zeros((1, n)), np.zeros((1, m))), dt, method="bilinear")
    return np.asarray(Ad), np.asarray(Bd)
