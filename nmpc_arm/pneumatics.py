"""The pneumatic joint model, written once for numpy arrays and CasADi symbols alike.

Per joint i:  tau_i = gamma0·P0 − gamma1·P1 − k_s(q)·q − k_d·q̇,   k_s(q) = k0 + k2·q²  [N·m]
Per bladder:  dP/dt = −alpha·P + beta·Pd                                        [kPa/s]

Layouts used everywhere in nmpc_arm (n joints, na actuated):
    x = [q (n), v (n), p (2·na)]      p = [P0_a0, P1_a0, P0_a1, P1_a1, ...]  [rad, rad/s, kPa]
    u = pd (2·na)                     commanded pressures, same interleaving  [kPa]
Only arithmetic is used, so q, v, p, pd may be numpy arrays or casadi SX/MX column vectors.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Any

import casadi as ca
import numpy as np

from .params import ArmParams, JointParams

_CASADI_TYPES = (ca.SX, ca.MX, ca.DM)


def _vec(like: Any, values: np.ndarray) -> Any:
    """values as a constant of the same algebra as `like` (DM column for CasADi, else ndarray)."""
    if isinstance(like, _CASADI_TYPES):
        return ca.DM(np.asarray(values, dtype=float).reshape(-1, 1))
    return np.asarray(values, dtype=float)


def joint_torque(joint: JointParams, q: Any, qd: Any, p0: Any, p1: Any) -> Any:
    """Net torque [N·m] of one joint: bladders, restoring stiffness, damping (scalars or arrays)."""
    return (joint.gamma0_nm_per_kpa * p0 - joint.gamma1_nm_per_kpa * p1
            - joint.stiffness_nm_per_rad(q) * q - joint.kd_nms_per_rad * qd)


def pressure_rate(joint: JointParams, p: Any, pd: Any) -> Any:
    """First-order bladder pressure model dP/dt [kPa/s] for measured p and commanded pd [kPa]."""
    return -joint.alpha_per_s * p + joint.beta_per_s * pd


@dataclass(frozen=True)
class ArmPneumatics:
    """Vectorised pneumatic model of a whole arm (see module docstring for the layouts)."""

    params: ArmParams

    @property
    def n(self) -> int:
        return self.params.n_joints

    @property
    def na(self) -> int:
        return self.params.n_actuated

    @property
    def nx(self) -> int:
        return 2 * self.n + 2 * self.na

    @property
    def nu(self) -> int:
        return 2 * self.na

    def _col(self, attr: str, actuated_only: bool) -> np.ndarray:
        joints = self.params.actuated_joints() if actuated_only else self.params.joints
        return np.array([getattr(j, attr) for j in joints], dtype=float)

    def selection(self) -> np.ndarray:
        """S (n, na): maps per-actuated-joint torques onto all joints."""
        s = np.zeros((self.n, self.na))
        for k, i in enumerate(self.params.actuated_indices):
            s[i, k] = 1.0
        return s

    def bladder_matrix(self) -> np.ndarray:
        """G (n, 2·na): bladder torques on all joints = G @ p  [N·m/kPa]."""
        g = np.zeros((self.n, self.nu))
        for k, i in enumerate(self.params.actuated_indices):
            j = self.params.joints[i]
            g[i, 2 * k], g[i, 2 * k + 1] = j.gamma0_nm_per_kpa, -j.gamma1_nm_per_kpa
        return g

    @cached_property
    def _coeffs(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(k0, k2, kd, G) as constant arrays, computed once (hot path of the plant)."""
        return (self._col("k_stiff_nm_per_rad", False), self._col("k_stiff_quad_nm_per_rad3", False),
                self._col("kd_nms_per_rad", False), self.bladder_matrix())

    def torque(self, q: Any, v: Any, p: Any) -> Any:
        """Joint torques [N·m] (n,) from angles q (n,), velocities v (n,), pressures p (2·na,)."""
        k0, k2, kd, G = self._coeffs
        if isinstance(p, _CASADI_TYPES) or isinstance(q, _CASADI_TYPES) or isinstance(v, _CASADI_TYPES):
            k0, k2, kd = _vec(ca.SX(1), k0), _vec(ca.SX(1), k2), _vec(ca.SX(1), kd)
            return ca.mtimes(ca.DM(G), p) - (k0 + k2 * q * q) * q - kd * v
        return G @ p - (k0 + k2 * q * q) * q - kd * v

    def pressure_rate(self, p: Any, pd: Any) -> Any:
        """dP/dt [kPa/s] (2·na,) of the first-order model."""
        alpha = _vec(p, np.repeat(self._col("alpha_per_s", True), 2))
        beta = _vec(p, np.repeat(self._col("beta_per_s", True), 2))
        return -alpha * p + beta * pd

    def pressure_limits_kpa(self) -> tuple[np.ndarray, np.ndarray]:
        """(p_min, p_max) [kPa], each (2·na,)."""
        return (np.repeat(self._col("p_min_kpa", True), 2), np.repeat(self._col("p_max_kpa", True), 2))

    def slew_kpa_per_s(self) -> np.ndarray:
        """|dPd/dt| limit [kPa/s] (2·na,)."""
        return np.repeat(self._col("slew_kpa_per_s", True), 2)

    def split(self, x: Any) -> tuple[Any, Any, Any]:
        """(q, v, p) views of a state x (nx,)."""
        n = self.n
        return x[:n], x[n:2 * n], x[2 * n:]

    def static_pressures(self, q: np.ndarray, tau_extra_nm: np.ndarray, p_mean_kpa: float) -> np.ndarray:
        """Bladder pressures (2·na,) holding angles q [rad] against extra torques tau_extra (n,) [N·m]
        (e.g. gravity g(q)) with mean pressure p_mean per joint: solves gamma0·P0 − gamma1·P1 =
        k_s(q)·q + tau_extra with (P0 + P1)/2 = p_mean. Not clipped to limits."""
        q = np.asarray(q, dtype=float)
        out = np.zeros(self.nu)
        for k, i in enumerate(self.params.actuated_indices):
            j = self.params.joints[i]
            need = j.stiffness_nm_per_rad(q[i]) * q[i] + tau_extra_nm[i]
            g0, g1 = j.gamma0_nm_per_kpa, j.gamma1_nm_per_kpa
            # g0·P0 − g1·(2m − P0) = need  →  P0 = (need + 2·g1·m) / (g0 + g1)
            p0 = (need + 2.0 * g1 * p_mean_kpa) / (g0 + g1)
            out[2 * k], out[2 * k + 1] = p0, 2.0 * p_mean_kpa - p0
        return out
