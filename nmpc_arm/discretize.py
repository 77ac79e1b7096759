"""Discretisation of linear models."""

from __future__ import annotations

import numpy as np
from scipy.linalg import LinAlgError
from scipy.signal import cont2discrete

from .errors import NonFiniteError, ParameterError, ShapeError


def bilinear(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Bilinear (Tustin) discretisation of x' = A x + B u with step dt [s] (paper eq. 7).

    Returns (Ad, Bd) such that x[k+1] = Ad x[k] + Bd u[k]. A (n, n), B (n, m) or (n,).
    Uses scipy.signal.cont2discrete(method='bilinear'), which gives exactly
    Ad = (I − A·dt/2)⁻¹(I + A·dt/2),  Bd = (I − A·dt/2)⁻¹·B·dt
    (the trapezoid rule for the state with u held over the step; no √dt scaling of Bd).
    Raises ShapeError, NonFiniteError, or ParameterError for a bad dt or singular I − A·dt/2.
    """
    A = np.atleast_2d(np.asarray(A, dtype=float))
    B = np.asarray(B, dtype=float)
    if B.ndim == 1:
        B = B.reshape(-1, 1)
    n = A.shape[0]
    if A.shape != (n, n):
        raise ShapeError("A", A.shape, "(n, n)")
    if B.ndim != 2 or B.shape[0] != n:
        raise ShapeError("B", B.shape, f"({n}, m)")
    for name, arr in (("A", A), ("B", B)):
        if not np.all(np.isfinite(arr)):
            raise NonFiniteError(name, arr)
    is_real = isinstance(dt, (int, float, np.number)) and not isinstance(dt, bool)
    if not (is_real and np.isfinite(dt) and dt > 0):
        raise ParameterError("dt", dt, "a finite number > 0 [s]", "bilinear")
    m = B.shape[1]
    try:
        Ad, Bd, _, _, _ = cont2discrete((A, B, np.zeros((1, n)), np.zeros((1, m))), dt, method="bilinear")
    except LinAlgError:
        raise ParameterError("dt", dt, "a step with I - A·dt/2 invertible (A has an eigenvalue 2/dt)",
                             "bilinear") from None
    return np.asarray(Ad), np.asarray(Bd)
