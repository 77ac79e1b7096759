"""Dynamics: the paper's decoupled per-joint linear model, and (CasADi) the coupled whole arm."""

from __future__ import annotations

import numpy as np

from .params import JointParams


def joint_linear_model(
    joint: JointParams, inertia_kgm2: float, q_lin_rad: float = 0.0, k_extra_nm_per_rad: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """The paper's four-state decoupled joint model (eq. 2, 3–6) in continuous time.

    State [q̇, q, P0, P1] [rad/s, rad, kPa, kPa], input [Pd0, Pd1] [kPa]:
        I·q̈ = gamma0·P0 − gamma1·P1 − (k_s(q_lin) + k_extra)·q − k_d·q̇,   Ṗ = −alpha·P + beta·Pd.
    The stiffness is the secant k_s(q_lin) = k0 + k2·q_lin², held constant over the horizon as in the
    paper; k_extra [N·m/rad] adds e.g. a linearised gravity stiffness. Returns A (4, 4), B (4, 2).
    """
    inertia = float(inertia_kgm2)
    if not inertia > 0:
        from .errors import ParameterError

        raise ParameterError("inertia_kgm2", inertia_kgm2, "> 0", f"joint '{joint.name}'")
    k = float(joint.stiffness_nm_per_rad(q_lin_rad)) + k_extra_nm_per_rad
    a, b = joint.alpha_per_s, joint.beta_per_s
    A = np.array([
        [-joint.kd_nms_per_rad / inertia, -k / inertia, joint.gamma0_nm_per_kpa / inertia, -joint.gamma1_nm_per_kpa / inertia],
        [1.0, 0.0, 0.0, 0.0],
        [0.0, 0.0, -a, 0.0],
        [0.0, 0.0, 0.0, -a],
    ])
    B = np.array([[0.0, 0.0], [0.0, 0.0], [b, 0.0], [0.0, b]])
    return A, B
