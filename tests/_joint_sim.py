"""Independent truth for the decoupled-MPC tests: the grub's nonlinear joint, simulated from first principles.

I q̈ = pneumatics.joint_torque(q, q̇, P0, P1) − m g (L/2) sin q,  Ṗ = pneumatics.pressure_rate(P, Pd);
I and m g L/2 are computed here from the grub's stated rod (0.25 kg, 0.35 m, radius 0.06 m), not from
Pinocchio. Fixed-step RK4 at 1.2 kHz, commands held between the controller's 300 Hz ticks.
Also the setup the decoupled-MPC tests share: the paper's step series and an estimate builder.
"""

from __future__ import annotations

import math

import numpy as np

from nmpc_arm.params import JointParams
from nmpc_arm.pneumatics import joint_torque, pressure_rate
from nmpc_arm.signals import StateEstimate

MASS_KG, LENGTH_M, RADIUS_M = 0.25, 0.35, 0.06
INERTIA_KGM2 = MASS_KG * (3 * RADIUS_M**2 + LENGTH_M**2) / 12 + MASS_KG * (LENGTH_M / 2) ** 2
SUBSTEPS = 4  # 4 × 300 Hz = 1.2 kHz
PAPER_STEPS_RAD = [math.radians(a) for a in (30, 60, 30, 0, -30, -60, -30, 0)]  # the paper's step series
T_EACH_S = 2.5  # [s] per step


def estimate_at(params, q, v=None, p=None) -> StateEstimate:
    """StateEstimate at t = 0 with q (n,) [rad]; v (n,) [rad/s] default 0, p (2·na,) [kPa] default 50."""
    n, na = params.n_joints, params.n_actuated
    return StateEstimate(0.0, np.asarray(q, float), np.zeros(n) if v is None else np.asarray(v, float),
                         np.full(2 * na, 50.0) if p is None else np.asarray(p, float))


def _f(joint: JointParams, x: np.ndarray, pd: np.ndarray) -> np.ndarray:
    q, v, p0, p1 = x
    tau = joint_torque(joint, q, v, p0, p1) - MASS_KG * 9.81 * (LENGTH_M / 2) * math.sin(q)
    return np.array([v, tau / INERTIA_KGM2, pressure_rate(joint, p0, pd[0]), pressure_rate(joint, p1, pd[1])])


def simulate(ctrl, joint: JointParams, goals_rad, t_each_s: float, p0_kpa: float = 50.0):
    """Closed loop from rest at q = 0; returns (t (K,), q (K,), u (K, 2), steps) per controller tick."""
    x = np.array([0.0, 0.0, p0_kpa, p0_kpa])
    h = ctrl.dt_s / SUBSTEPS
    ctrl.reset(StateEstimate(0.0, x[:1].copy(), x[1:2].copy(), x[2:].copy()))
    ts, qs, us, steps, t = [], [], [], [], 0.0
    for goal in goals_rad:
        for _ in range(int(round(t_each_s / ctrl.dt_s))):
            est = StateEstimate(t, x[:1].copy(), x[1:2].copy(), x[2:].copy())
            st = ctrl.step(t, est, np.array([goal]))
            u = st.u_kpa
            for _ in range(SUBSTEPS):
                k1 = _f(joint, x, u)
                k2 = _f(joint, x + h / 2 * k1, u)
                k3 = _f(joint, x + h / 2 * k2, u)
                k4 = _f(joint, x + h * k3, u)
                x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            t += ctrl.dt_s
            ts.append(t)
            qs.append(x[0])
            us.append(u.copy())
            steps.append(st)
    return np.array(ts), np.array(qs), np.array(us), steps


def step_figures(ts, qs, goals_rad, t_each_s: float, q_start: float = 0.0):
    """Per step: (overshoot [%] relative to the step size, |final error| [rad])."""
    out, start = [], q_start
    for i, goal in enumerate(goals_rad):
        y = qs[(ts > i * t_each_s) & (ts <= (i + 1) * t_each_s + 1e-9)]
        frac = (y - start) / (goal - start)
        out.append((max(0.0, float(frac.max()) - 1.0) * 100.0, abs(float(y[-1]) - goal)))
        start = goal
    return out
