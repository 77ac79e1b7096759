"""Why the paper's two-state MPC does or does not overshoot: a reduced grub loop (docs/model.md, 'The
hardware profile', calibration).

The true grub joint (preset: inertia M(q)_00 from Pinocchio, k_s(q), k_d, gravity) driven through an inner
pressure loop of the simplest kind that can be first order or not, per bladder,

    dP/dt = a·(e + ki·∫e),   e = Pd(t − delay) − P,   |dP/dt| ≤ rate   (conditional integration),

i.e. a PI loop on an integrating bladder: ki = 0 is the controllers' own first-order model with α = a;
ki > 0 is underdamped for ki > a/4 (ζ = ½·sqrt(a/ki)). The two-state and four-state MPCs (committed
identified files, ideal profile unless run() is given profile='hardware'; default weights unless given;
T = 20, 300 Hz) see the true state (no estimator); the
four-state's model gets α = β = a. No bladder volumes, valves, fabric or drift: only the question "which
pressure loop makes the two-state overshoot and the four-state not". Prints mean rise / settling /
overshoot over the 8-step series (30° steps, held 5 s).

    python tools/pressure_loop_overshoot.py a:ki[:rate] ...      e.g.  15:0  1.5:0  1.5:1.5  1:2
"""

from __future__ import annotations

import math
import sys
from dataclasses import replace

import numpy as np
import pinocchio as pin

from nmpc_arm.control.registry import make_controller
from nmpc_arm.control.weights import MpcWeights
from nmpc_arm.metrics import step_metrics
from nmpc_arm.models import identified_path
from nmpc_arm.params import grub, load_params
from nmpc_arm.signals import StateEstimate

GOALS_DEG = (30.0, 60.0, 30.0, 0.0, -30.0, -60.0, -30.0, 0.0)


def run(controller: str, a: float, ki: float, rate: float = math.inf, delay_s: float = 0.0175,
        hold_s: float = 5.0, weights: MpcWeights | None = None, profile: str = "ideal") -> list:
    """Per-step (rise [s], settling [s], overshoot [%]) of `controller` on the reduced loop; weights: the
    MPC's (None: the controller's default); profile: whose identified files the MPCs are built on."""
    truth = grub()
    j, model = truth.joints[0], truth.model()
    data = model.createData()
    form = "impedance" if controller == "two-state" else "decoupled"
    mp = load_params(identified_path("grub", form, profile))
    if controller == "four-state":
        mp = mp.with_joints([replace(mp.joints[0], alpha_per_s=a, beta_per_s=a)])
    ctrl = make_controller(controller, mp, weights)
    dt, sub = 1.0 / 300.0, 4
    h = dt / sub
    q, v, p, integ = 0.0, 0.0, np.array([50.0, 50.0]), np.zeros(2)
    queue = [p.copy()] * (int(round(delay_s / h)) + 1)
    ctrl.reset(StateEstimate(0.0, np.array([q]), np.array([v]), p.copy()), p.copy())
    t_log, q_log = [], []
    for k in range(int(len(GOALS_DEG) * hold_s / dt)):
        t = k * dt
        goal = math.radians(GOALS_DEG[min(int(t // hold_s), len(GOALS_DEG) - 1)])
        u = ctrl.step(t, StateEstimate(t, np.array([q]), np.array([v]), p.copy()), np.array([goal])).u_kpa
        for _ in range(sub):
            queue.append(np.asarray(u, float))
            e = queue.pop(0) - p
            rate_p = a * (e + ki * integ)
            if ki:
                integ = integ + np.where(np.abs(rate_p) < rate, h * e, 0.0)
            p = p + h * np.clip(rate_p, -rate, rate)
            qa = np.array([q])
            tau = (j.gamma0_nm_per_kpa * p[0] - j.gamma1_nm_per_kpa * p[1] - j.stiffness_nm_per_rad(q) * q
                   - j.kd_nms_per_rad * v - pin.computeGeneralizedGravity(model, data, qa)[0])
            v += h * tau / pin.crba(model, data, qa)[0, 0]
            q += h * v
        t_log.append(t + dt), q_log.append(math.degrees(q))
    t_arr, q_arr, out, prev = np.array(t_log), np.array(q_log), [], 0.0
    for i, g in enumerate(GOALS_DEG):
        sel = (t_arr >= i * hold_s) & (t_arr < (i + 1) * hold_s)
        m = step_metrics(t_arr[sel] - t_arr[sel][0], q_arr[sel], prev, g)
        out.append((m.rise_time_s, m.settling_time_s, m.overshoot_pct))
        prev = g
    return out


def main(argv: list[str]) -> None:
    for spec in argv or ["15:0", "1.5:0", "1.5:1.5"]:
        a, ki, *rest = (float(x) for x in spec.split(":"))
        for name in ("two-state", "four-state"):
            f = np.array(run(name, a, ki, rest[0] if rest else math.inf), float)
            print(f"a = {a:g} 1/s, ki = {ki:g} 1/s{f', rate {rest[0]:g} kPa/s' if rest else ''}: {name:10s} "
                  f"rise {np.nanmean(f[:, 0]):.2f} s, settling {np.nanmean(f[:, 1]):.2f} s "
                  f"({int(np.isfinite(f[:, 1]).sum())}/8 settled), overshoot {np.nanmean(f[:, 2]):.1f} %")


if __name__ == "__main__":
    main(sys.argv[1:])
