"""RealtimeNmpc: the real-time iteration solves the coupled NMPC's problem, reaches goals within every
limit on the simulated robot, falls back safely, and reuses its compiled code."""

import numpy as np
import pytest

from nmpc_arm.control.rti import RealtimeNmpc, RtiOptions
from nmpc_arm.dynamics import ArmDynamics
from nmpc_arm.errors import GoalOutOfLimitsError, ParameterError
from nmpc_arm.params import king_louie_arm
from nmpc_arm.signals import StateEstimate

GOAL_RAD = np.radians([30.0, 20.0, 15.0, 45.0, 20.0])


@pytest.fixture(scope="session")
def arm():
    return king_louie_arm()


@pytest.fixture(scope="session")
def cache(tmp_path_factory):
    return str(tmp_path_factory.mktemp("nmpc_arm_cache"))


@pytest.fixture(scope="session")
def first_build(arm, cache):
    return RealtimeNmpc(arm, options=RtiOptions(cache_dir=cache))


def _rest_estimate(arm):
    dyn = ArmDynamics(arm)
    n = arm.n_joints
    p = dyn.static_pressures(np.zeros(n))
    return StateEstimate(0.0, np.zeros(n), np.zeros(n), p)


def test_second_construction_loads_the_cached_library(arm, cache, first_build):
    from nmpc_arm.codegen import find_compiler

    if find_compiler() is None:
        pytest.skip("no C compiler")
    assert first_build.build.stage.compiled_now and first_build.build.stage.path.exists()
    second = RealtimeNmpc(arm, options=RtiOptions(cache_dir=cache))
    assert not second.build.stage.compiled_now and second.build.stage.cached
    assert second.build.stage.path == first_build.build.stage.path


def test_options_are_validated():
    with pytest.raises(ParameterError, match="blocks"):
        RtiOptions(horizon_steps=20, blocks=(1, 2, 3))
    with pytest.raises(ParameterError, match="opt_level"):
        RtiOptions(opt_level="-O9")


def test_goal_outside_limits_raises(arm, first_build):
    est = _rest_estimate(arm)
    first_build.reset(est)
    with pytest.raises(GoalOutOfLimitsError):
        first_build.step(0.0, est, np.radians([30.0, 20.0, 15.0, 170.0, 20.0]))


def test_converged_iterations_solve_the_coupled_nmpc_problem(arm, cache):
    """Without move blocking, RTI iterated at one instant converges to CoupledNmpc's Ipopt solution of
    the same transcription (whole predicted trajectory: 1e-3 rad and rad/s, 1e-2 kPa, i.e. 2e-4 of the
    50 kPa operating pressure, at Ipopt's tol = 1e-6)."""
    from nmpc_arm.control.nmpc import CoupledNmpc

    est = _rest_estimate(arm)
    ref = CoupledNmpc(arm, cache_dir=cache)
    ref.reset(est, est.p_kpa)
    r = ref.step(0.0, est, GOAL_RAD)
    assert r.status == "ok"
    rti = RealtimeNmpc(arm, options=RtiOptions(blocks=None, cache_dir=cache))
    rti.reset(est, est.p_kpa)
    out = rti.converge(est.state_vector(), GOAL_RAD, iterations=15)
    assert out.status == "ok"
    np.testing.assert_allclose(out.u_kpa, r.u_kpa, atol=1e-2)
    np.testing.assert_allclose(out.x_pred[:, :12], r.x_pred[:, :12], atol=1e-3)
    np.testing.assert_allclose(out.x_pred[:, 12:], r.x_pred[:, 12:], atol=1e-2)


def test_qp_failure_falls_back_to_the_shifted_plan_within_limits(arm, cache):
    c = RealtimeNmpc(arm, options=RtiOptions(cache_dir=cache))
    est = _rest_estimate(arm)
    c.reset(est, est.p_kpa)
    good = c.step(0.0, est, GOAL_RAD)
    plan = c._plan.copy()
    c._qp_eval = lambda: c._qp_io["x"].fill(np.nan)  # a solver returning garbage
    bad = c.step(1.0 / 300.0, est, GOAL_RAD)
    assert bad.fallback_used and bad.status.startswith("fallback: shifted previous plan")
    expected, _ = c.limits.enforce(plan[1], good.u_kpa)
    np.testing.assert_allclose(bad.u_kpa, expected, atol=1e-12)
    assert np.all(np.isfinite(bad.u_kpa))
    for k in range(2, 40):  # the plan runs out: hold the previous command
        last = c.step(k / 300.0, est, GOAL_RAD)
        assert last.fallback_used and np.all(np.isfinite(last.u_kpa))
    assert last.status.startswith("fallback: hold")


@pytest.mark.slow
def test_closed_loop_reaches_goal_within_limits_and_tracks_coupled_nmpc(arm, cache):
    """On the simulated robot (valve/PID pressure loop, 1.2 kHz), RTI reaches a multi-joint goal like
    the converged Ipopt NMPC: final angles within 0.5° of the goal, trajectories within 0.2° of Ipopt's,
    no limit ever violated, no fallback."""
    from nmpc_arm.control.nmpc import CoupledNmpc
    from nmpc_arm.runner import GoalSchedule, RunConfig, run_closed_loop

    dyn = ArmDynamics(arm)
    x0 = np.concatenate([np.zeros(12), dyn.static_pressures(np.zeros(6))])
    goals, cfg = GoalSchedule.constant(GOAL_RAD), RunConfig(duration_s=2.0)
    logs = {}
    for name, ctrl in (("rti", RealtimeNmpc(arm, options=RtiOptions(cache_dir=cache))),
                       ("ipopt", CoupledNmpc(arm, cache_dir=cache))):
        logs[name] = run_closed_loop(arm, ctrl, goals, cfg, x0=x0)
    log = logs["rti"]
    act = list(arm.actuated_indices)
    q = log["q_true_rad"][:, act]
    assert np.degrees(np.abs(q[-1] - GOAL_RAD)).max() < 0.5
    q_ref = logs["ipopt"]["q_true_rad"][:, act]
    print("max |q_rti - q_ipopt| deg", np.degrees(np.abs(q - q_ref)).max())
    assert np.degrees(np.abs(q - q_ref)).max() < 0.2
    u = log["u_cmd_kpa"]
    from nmpc_arm.control.base import CommandLimits

    cl = CommandLimits.of(arm, 1.0 / 300.0)
    assert np.all(u >= cl.p_min_kpa - 1e-9) and np.all(u <= cl.p_max_kpa + 1e-9)
    assert np.all(np.abs(np.diff(u, axis=0)) <= cl.slew_per_step_kpa + 1e-9)
    qmin, qmax = arm.q_limits_rad
    assert np.all(log["q_true_rad"] >= qmin) and np.all(log["q_true_rad"] <= qmax)
    assert not log["fallback_used"].any() and not log["limit_violations"].any()
