"""CoupledNmpc: closed loop on a simulation of the model itself, limits, prediction, warm start, fallback."""

from __future__ import annotations

import math

import numpy as np
import pytest
from _strategies import ARM_STATE_AND_GOAL
from hypothesis import HealthCheck, given, settings

from nmpc_arm.control.base import CommandLimits, Controller
from nmpc_arm.control.nmpc import CoupledNmpc
from nmpc_arm.control.settings import NmpcSettings
from nmpc_arm.dynamics import ArmDynamics
from nmpc_arm.errors import GoalOutOfLimitsError, ParameterError
from nmpc_arm.params import grub, king_louie_arm
from nmpc_arm.plant import Plant
from nmpc_arm.signals import StateEstimate

SLEW_TOL_KPA = 1e-9  # CommandLimits.enforce clips exactly; only float rounding remains


def _estimate(x: np.ndarray, n: int, t_s: float = 0.0) -> StateEstimate:
    return StateEstimate(t_s, x[:n].copy(), x[n:2 * n].copy(), x[2 * n:].copy())


def _closed_loop(ctl: CoupledNmpc, goal: np.ndarray, seconds: float, plant: ArmDynamics | Plant | None = None,
                 x0: np.ndarray | None = None):
    """Run ctl against `plant`: an ArmDynamics (RK4 at 1.2 kHz of that model; default: the controller's
    own model) or the full simulated robot (nmpc_arm.plant.Plant, valves and pressure PIDs). Checks the
    command limits at every step. Returns (times, states, steps)."""
    plant = plant or ctl.dynamics
    n = ctl.params.n_joints
    lim = CommandLimits.of(ctl.params, ctl.dt_s)
    if isinstance(plant, Plant):
        per_tick = int(round(ctl.dt_s / plant.config.dt_s))

        def advance(x, u):
            plant.set_command(u)
            plant.step(per_tick)
            return plant.x
        x = plant.x
    else:
        sim = plant.rk4_step(ctl.dt_s, 4)

        def advance(x, u):
            return np.asarray(sim(x, u)).ravel()
        x = np.zeros(plant.nx) if x0 is None else x0.copy()
    u_prev = np.clip(x[2 * n:], lim.p_min_kpa, lim.p_max_kpa)
    ts, xs, steps = [], [], []
    for k in range(int(round(seconds / ctl.dt_s))):
        r = ctl.step(k * ctl.dt_s, _estimate(x, n, k * ctl.dt_s), goal)
        assert np.all(np.isfinite(r.u_kpa))
        assert np.all(r.u_kpa >= lim.p_min_kpa) and np.all(r.u_kpa <= lim.p_max_kpa)
        assert np.all(np.abs(r.u_kpa - u_prev) <= lim.slew_per_step_kpa + SLEW_TOL_KPA)
        u_prev = r.u_kpa
        x = advance(x, r.u_kpa)
        ts.append((k + 1) * ctl.dt_s)
        xs.append(x)
        steps.append(r)
    return np.array(ts), np.array(xs), steps


def test_is_a_controller_and_validates_options():
    ctl = CoupledNmpc(grub())
    assert isinstance(ctl, Controller)
    with pytest.raises(ParameterError, match="not_an_option"):
        CoupledNmpc(grub(), settings=NmpcSettings(solver_options={"not_an_option": 1}))
    with pytest.raises(ParameterError, match="bogus_ipopt_option"):
        CoupledNmpc(grub(), settings=NmpcSettings(solver_options={"ipopt": {"bogus_ipopt_option": 1}}))
    with pytest.raises(ParameterError, match="solver"):
        CoupledNmpc(grub(), settings=NmpcSettings(solver="fatrop"))
    with pytest.raises(ParameterError, match="horizon"):
        CoupledNmpc(grub(), settings=NmpcSettings(horizon=0))
    with pytest.raises(ParameterError, match="step_s"):
        CoupledNmpc(grub(), settings=NmpcSettings(step_s=-0.01))
    with pytest.raises(GoalOutOfLimitsError, match="grub"):
        ctl.step(0.0, _estimate(np.zeros(4), 1), np.array([math.radians(85.0)]))


@pytest.mark.slow
def test_grub_reaches_30_degrees_and_holds():
    ctl = CoupledNmpc(grub())
    goal = np.array([math.radians(30.0)])
    t, xs, steps = _closed_loop(ctl, goal, 3.0)
    q = xs[:, 0]
    hold = t >= 2.0
    assert np.max(np.abs(q[hold] - goal[0])) < math.radians(0.5)  # reached and held within 0.5°
    assert np.max(q) < goal[0] + math.radians(3.0)  # no large overshoot
    assert not any(s.fallback_used for s in steps)


@pytest.mark.slow
def test_grub_with_coarse_prediction_step_and_known_payload():
    ctl = CoupledNmpc(grub(), settings=NmpcSettings(horizon=15, step_s=0.02, payload_kg=0.3))
    plant = ArmDynamics(grub(), payload_kg=0.3)
    goal = np.array([math.radians(-30.0)])
    t, xs, _ = _closed_loop(ctl, goal, 3.0, plant=plant)
    assert np.max(np.abs(xs[t >= 2.0, 0] - goal[0])) < math.radians(0.5)


@pytest.mark.slow
def test_arm_reaches_a_gravity_loaded_goal_on_the_simulated_robot():
    """The full plant (valve PIDs instead of the first-order pressure model the NMPC predicts with)."""
    params = king_louie_arm()
    ctl = CoupledNmpc(params)
    goal = np.array([0.5, 0.3, 0.2, 0.6, 0.3])  # flexed shoulder and elbow: gravity loads every joint
    assert np.linalg.norm(ctl.dynamics.gravity_torque(np.r_[0.0, goal])) > 1.0  # N·m: gravity loaded
    plant = Plant(params)
    t, xs, steps = _closed_loop(ctl, goal, 4.0, plant=plant)
    q_act = xs[:, list(params.actuated_indices)]
    assert np.max(np.abs(q_act[t >= 3.5] - goal)) < 0.005  # rad, reached and held
    assert plant.limit_violations == 0
    assert sum(s.fallback_used for s in steps) == 0


@pytest.mark.slow
def test_grub_on_the_simulated_robot():
    plant = Plant(grub())
    goal = np.array([math.radians(30.0)])
    t, xs, _ = _closed_loop(CoupledNmpc(grub()), goal, 3.0, plant=plant)
    assert np.max(np.abs(xs[t >= 2.0, 0] - goal[0])) < math.radians(0.5)
    assert plant.limit_violations == 0


def test_prediction_matches_a_fine_forward_simulation():
    params = king_louie_arm()
    ctl = CoupledNmpc(params)
    dyn = ctl.dynamics
    rng = np.random.default_rng(5)
    q0 = np.r_[0.05, rng.uniform(0.1, 0.4, 5)]
    x0 = np.concatenate([q0, rng.normal(0, 0.3, dyn.n), dyn.static_pressures(q0, 50.0)])
    r = ctl.step(0.0, _estimate(x0, dyn.n), np.array([0.8, 0.5, -0.3, 1.0, 0.4]))
    assert r.status == "ok"
    u_plan = r.info["u_plan_kpa"]
    assert r.x_pred.shape == (ctl.horizon + 1, dyn.nx)
    fine = dyn.rk4_step(ctl.step_s, 20)  # RK4 at 6 kHz: error far below the transcription's
    x, sim = x0.copy(), [x0.copy()]
    for u in u_plan:
        x = np.asarray(fine(x, u)).ravel()
        sim.append(x)
    sim = np.array(sim)
    n = dyn.n
    # trapezoidal rule, h = 1/300 s: O(h³) local error; the stiff wrist modes (|λ| up to ≈ 735 1/s)
    # excited by the random initial velocities (≈ 0.3 rad/s) dominate the velocity error
    assert np.max(np.abs(r.x_pred[:, :n] - sim[:, :n])) < 3e-4  # rad (the joints move ≈ 0.03 rad)
    assert np.max(np.abs(r.x_pred[:, n:2 * n] - sim[:, n:2 * n])) < 0.15  # rad/s
    assert np.max(np.abs(r.x_pred[:, 2 * n:] - sim[:, 2 * n:])) < 1e-9  # kPa: exact zero-order hold
    assert np.max(np.abs(r.x_pred[0] - x0)) == 0.0


def test_warm_start_reduces_iterations():
    params = king_louie_arm()
    ctl = CoupledNmpc(params)
    dyn = ctl.dynamics
    goal = np.array([0.5, 0.3, 0.2, 0.6, 0.3])
    _, xs, steps = _closed_loop(ctl, goal, 10 * ctl.dt_s)
    x = xs[-1]
    warm = ctl.step(0.0, _estimate(x, dyn.n), goal)
    assert warm.info["warm_start"]
    cold_ctl = CoupledNmpc(params)
    cold_ctl.reset(_estimate(x, dyn.n), u_prev_kpa=steps[-1].u_kpa)
    cold = cold_ctl.step(0.0, _estimate(x, dyn.n), goal)
    assert not cold.info["warm_start"]
    assert warm.status == cold.status == "ok"
    assert warm.iterations < cold.iterations, (warm.iterations, cold.iterations)
    # kPa: the same optimum to Ipopt's tol = 1e-4 (measured 4e-3 kPa apart; the pressure cost is flat, S = 1e-5)
    np.testing.assert_allclose(warm.u_kpa, cold.u_kpa, atol=0.05)


def test_failed_solves_fall_back_to_the_shifted_plan_then_hold():
    params = grub()
    ctl = CoupledNmpc(params, settings=NmpcSettings(horizon=5))
    goal = np.array([math.radians(30.0)])
    x = np.zeros(4)
    first = ctl.step(0.0, _estimate(x, 1), goal)
    assert not first.fallback_used
    plan = first.info["u_plan_kpa"]
    ctl.max_solve_time_s = 1e-9  # every later solve is "too late"
    lim = CommandLimits.of(params, ctl.dt_s)
    u_prev = first.u_kpa
    for k in range(1, 8):
        r = ctl.step(k * ctl.dt_s, _estimate(x, 1), goal)
        assert r.fallback_used
        if k < len(plan):
            assert r.status.startswith("fallback: shifted previous plan (time-out)")
            expected, _ = lim.enforce(plan[k], u_prev)
            np.testing.assert_array_equal(r.u_kpa, expected)
            np.testing.assert_array_equal(r.x_pred, first.x_pred[k:])
        else:
            assert r.status.startswith("fallback: holding previous command")
            np.testing.assert_array_equal(r.u_kpa, u_prev)
        u_prev = r.u_kpa


def test_solver_failure_without_plan_holds_the_command():
    ctl = CoupledNmpc(grub(), settings=NmpcSettings(solver_options={"ipopt": {"max_iter": 0}}))
    u_prev = np.array([70.0, 30.0])
    est = _estimate(np.array([0.1, 0.0, 70.0, 30.0]), 1)
    ctl.reset(est, u_prev_kpa=u_prev)
    r = ctl.step(0.0, est, np.array([math.radians(40.0)]))
    assert r.fallback_used and "Maximum_Iterations_Exceeded" in r.status
    np.testing.assert_array_equal(r.u_kpa, u_prev)


_ARM = king_louie_arm()
_ARM_CTL = CoupledNmpc(_ARM, settings=NmpcSettings(solver_options={"ipopt": {"max_iter": 30}}))
_LIM = CommandLimits.of(_ARM, _ARM_CTL.dt_s)


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(**ARM_STATE_AND_GOAL)
def test_any_state_and_goal_give_a_finite_in_limit_command(q, v, p, u_prev, goal_frac):
    lo, hi = _ARM.q_limits_rad
    idx = list(_ARM.actuated_indices)
    goal = lo[idx] + np.asarray(goal_frac) * (hi[idx] - lo[idx])
    est = StateEstimate(0.0, np.array(q), np.array(v), np.array(p))
    _ARM_CTL.reset(est, u_prev_kpa=np.array(u_prev))
    r = _ARM_CTL.step(0.0, est, goal)
    u_ref = np.clip(u_prev, _LIM.p_min_kpa, _LIM.p_max_kpa)
    assert np.all(np.isfinite(r.u_kpa))
    assert np.all(r.u_kpa >= _LIM.p_min_kpa) and np.all(r.u_kpa <= _LIM.p_max_kpa)
    assert np.all(np.abs(r.u_kpa - u_ref) <= _LIM.slew_per_step_kpa + SLEW_TOL_KPA)


_INTERRUPTED_RUN = """
import os, signal, sys, threading, time
from nmpc_arm.control.registry import make_controller
from nmpc_arm.experiments.setup import TrialSpec, run_trial
from nmpc_arm.params import grub
from nmpc_arm.runner import GoalSchedule
params = grub()
ctrl = make_controller("nmpc", params)
threading.Timer(2.0, lambda: os.kill(os.getpid(), signal.SIGINT)).start()
t0 = time.perf_counter()
try:
    run_trial(params, ctrl, TrialSpec(GoalSchedule.constant((0.5,)), 30.0, (), oracle=True))
except KeyboardInterrupt:
    print(f"interrupted after {time.perf_counter() - t0:.2f} s")
    sys.exit(0)
print("ran to the end")
"""


def test_ctrl_c_during_an_ipopt_solve_stops_the_run():
    """CasADi's Ipopt interface takes a SIGINT inside a solve as a solver exception (status
    NonIpopt_Exception_Thrown): the NMPC re-raises it as KeyboardInterrupt instead of reporting a fallback
    step and running on (a 30 s grub run, SIGINT at 2 s; the signal lands inside a solve, where the NMPC
    spends nearly all of a step)."""
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-c", _INTERRUPTED_RUN], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0 and "interrupted after" in done.stdout, (done.stdout, done.stderr[-2000:])
    assert float(done.stdout.split("interrupted after")[1].split()[0]) < 20.0


def test_interrupt_guard_reraises_a_sigint_the_block_swallowed():
    """A KeyboardInterrupt caught inside the guarded block (as CasADi's Ipopt interface does) is raised
    again after it; the previous SIGINT handler is back afterwards; without a signal nothing is raised."""
    import signal
    import threading

    from nmpc_arm.control.interrupt import interrupt_guard

    if threading.current_thread() is not threading.main_thread():
        pytest.skip("signals are delivered to the main thread only")
    before = signal.getsignal(signal.SIGINT)
    with interrupt_guard() as record:
        pass
    assert not record.interrupted
    with pytest.raises(KeyboardInterrupt):
        with interrupt_guard():
            try:
                signal.raise_signal(signal.SIGINT)
            except KeyboardInterrupt:
                pass
    assert signal.getsignal(signal.SIGINT) is before
