"""discretize.bilinear against the closed-form Tustin formulas, its pole map and DC gain, stability of
the paper's joint model, and its input errors."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from nmpc_arm.discretize import bilinear
from nmpc_arm.dynamics import joint_linear_model
from nmpc_arm.errors import NonFiniteError, ParameterError, ShapeError
from nmpc_arm.params import grub, king_louie_arm

DT = 1.0 / 300.0


def _tustin(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Ad = (I − A·dt/2)⁻¹(I + A·dt/2), Bd = (I − A·dt/2)⁻¹·B·dt, by explicit inversion."""
    eye = np.eye(A.shape[0])
    inv = np.linalg.inv(eye - 0.5 * dt * A)
    return inv @ (eye + 0.5 * dt * A), inv @ B * dt


def test_matches_closed_form_tustin():
    rng = np.random.default_rng(0)
    for n, m in ((1, 1), (3, 2), (4, 2), (6, 3)):
        A = rng.normal(0.0, 5.0, (n, n))
        B = rng.normal(0.0, 1.0, (n, m))
        for dt in (1e-3, DT, 0.05):
            Ad, Bd = bilinear(A, B, dt)
            Ad_ref, Bd_ref = _tustin(A, B, dt)
            np.testing.assert_allclose(Ad, Ad_ref, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(Bd, Bd_ref, rtol=1e-12, atol=1e-12)
            # the √dt-scaled variant (Bd = (I − A dt/2)⁻¹ B √dt) is *not* what is returned
            if n > 1:
                assert not np.allclose(Bd, Bd_ref / math.sqrt(dt), rtol=1e-3)


def test_scalar_first_order_lag_by_hand():
    """dP/dt = −alpha·P + beta·Pd: Ad = (1 − alpha·dt/2)/(1 + alpha·dt/2), Bd = beta·dt/(1 + alpha·dt/2)."""
    alpha, beta, dt = 15.0, 12.0, DT
    Ad, Bd = bilinear(np.array([[-alpha]]), np.array([beta]), dt)
    assert Ad.shape == (1, 1) and Bd.shape == (1, 1)
    assert Ad[0, 0] == pytest.approx((1 - alpha * dt / 2) / (1 + alpha * dt / 2), rel=1e-14)
    assert Bd[0, 0] == pytest.approx(beta * dt / (1 + alpha * dt / 2), rel=1e-14)


def test_trapezoid_rule_and_dc_gain():
    """x[k+1] − x[k] = dt/2·A(x[k] + x[k+1]) + dt·B·u, and the discrete DC gain (I − Ad)⁻¹Bd equals the
    continuous −A⁻¹B exactly (Tustin maps s = 0 to z = 1)."""
    A, B = joint_linear_model(grub().joints[0], inertia_kgm2=0.01)
    Ad, Bd = bilinear(A, B, DT)
    rng = np.random.default_rng(1)
    x, u = rng.normal(size=4), rng.normal(size=2)
    x1 = Ad @ x + Bd @ u
    np.testing.assert_allclose(x1 - x, 0.5 * DT * A @ (x + x1) + DT * B @ u, rtol=0, atol=1e-12)
    dc_discrete = np.linalg.solve(np.eye(4) - Ad, Bd)
    np.testing.assert_allclose(dc_discrete, -np.linalg.solve(A, B), rtol=1e-9, atol=1e-12)


def _paper_joint_models():
    """(name, A, B) of every actuated joint of both presets, inertia M_ii at q = 0 from Pinocchio."""
    out = []
    for params in (grub(), king_louie_arm()):
        model = params.build_model()
        M = pin.crba(model, model.createData(), np.zeros(model.nq))
        for i in params.actuated_indices:
            A, B = joint_linear_model(params.joints[i], inertia_kgm2=M[i, i])
            out.append((f"{params.name}:{params.joints[i].name}", A, B))
    return out


@pytest.mark.parametrize("dt", [1e-3, DT, 0.1, 1.0])
def test_preserves_stability_of_the_paper_joint_model(dt):
    """Poles map as z = (1 + λ·dt/2)/(1 − λ·dt/2): inside the unit circle for every step, even where
    forward Euler (z = 1 + λ·dt) is unstable."""
    euler_unstable = False
    for name, A, B in _paper_joint_models():
        lam = np.linalg.eigvals(A)
        assert np.all(lam.real < 0), name
        Ad, _ = bilinear(A, B, dt)
        z = np.linalg.eigvals(Ad)
        assert np.all(np.abs(z) < 1.0), (name, np.abs(z).max())
        expected = (1 + lam * dt / 2) / (1 - lam * dt / 2)
        np.testing.assert_allclose(np.sort_complex(z), np.sort_complex(expected), rtol=1e-9, atol=1e-12)
        euler_unstable |= bool(np.any(np.abs(1 + lam * dt) > 1.0))
    if dt >= 0.1:
        assert euler_unstable  # the comparison is not vacuous: these steps break forward Euler


def test_bad_shapes():
    with pytest.raises(ShapeError, match=r"A has shape \(2, 3\)"):
        bilinear(np.zeros((2, 3)), np.zeros((2, 1)), DT)
    with pytest.raises(ShapeError, match=r"B has shape \(3, 1\), expected \(2, m\)"):
        bilinear(np.eye(2), np.zeros((3, 1)), DT)
    with pytest.raises(ShapeError, match="B has shape"):
        bilinear(np.eye(2), np.zeros((2, 1, 1)), DT)
    with pytest.raises(ShapeError, match="A has shape"):
        bilinear(np.zeros((2, 2, 2)), np.zeros((2, 1)), DT)


@pytest.mark.parametrize("dt", [0.0, -0.01, math.nan, math.inf, "0.01", True])
def test_bad_dt(dt):
    with pytest.raises(ParameterError, match=r"dt = .*> 0"):
        bilinear(-np.eye(2), np.ones((2, 1)), dt)


def test_non_finite_and_singular():
    with pytest.raises(NonFiniteError, match="A contains non-finite"):
        bilinear(np.array([[math.nan]]), np.ones((1, 1)), DT)
    with pytest.raises(NonFiniteError, match="B contains non-finite"):
        bilinear(-np.eye(1), np.array([[math.inf]]), DT)
    with pytest.raises(ParameterError, match="eigenvalue 2/dt"):
        bilinear(np.array([[20.0]]), np.ones((1, 1)), 0.1)  # I − A·dt/2 = 0
