"""Actuation-delay compensation (nmpc_arm.control.delay): the schedule of the commands in flight, the
predictors against independent integrations, the closed loop of a compensated controller against the
undelayed loop shifted by the delay, and the identification of a delay from a step."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from nmpc_arm.control.delay import (
    CoupledDelayModel,
    DelayCompensated,
    delay_pieces,
    identify_delay,
)
from nmpc_arm.control.disturbance import OffsetFree
from nmpc_arm.control.linear_mpc import DecoupledLinearMpc
from nmpc_arm.control.registry import make_controller
from nmpc_arm.control.settings import LinearMpcSettings, MpcSettings, NmpcSettings, RtiSettings, SqpSettings
from nmpc_arm.dynamics import ArmDynamics
from nmpc_arm.errors import ParameterError
from nmpc_arm.params import grub, king_louie_arm
from nmpc_arm.plant import PlantConfig
from nmpc_arm.pressure_loop import PressureLoopConfig
from nmpc_arm.runner import GoalSchedule, RunConfig, run_closed_loop
from nmpc_arm.signals import StateEstimate
from nmpc_arm.statics import settled_configuration

DT = 1.0 / 300.0
ARM = king_louie_arm()
POSE1 = np.radians([40.0, 15.0, 10.0, 50.0, 10.0])


# ---------------------------------------------------------------------- schedule, settings, registry
def test_pieces_of_whole_and_fractional_delays():
    assert delay_pieces(0.0, DT) == ()
    assert delay_pieces(3 * DT, DT) == ((3, DT), (2, DT), (1, DT))
    pieces = delay_pieces(0.0205, DT)            # 6 periods + 0.5 ms
    assert [a for a, _ in pieces] == [7, 6, 5, 4, 3, 2, 1]
    assert pieces[0][1] == pytest.approx(0.0205 - 6 * DT, abs=1e-15)
    assert sum(d for _, d in pieces) == pytest.approx(0.0205, abs=1e-15)
    with pytest.raises(ParameterError, match="delay_s"):
        delay_pieces(-1e-3, DT)


def test_delay_setting_is_validated_and_kept_by_coerce():
    with pytest.raises(ParameterError, match="delay_s"):
        MpcSettings(delay_s=-0.01)
    with pytest.raises(ParameterError, match="delay_s"):
        MpcSettings(delay_s=float("nan"))
    assert RtiSettings.coerce(MpcSettings(delay_s=0.02)).delay_s == 0.02
    assert LinearMpcSettings.coerce(MpcSettings(delay_s=0.02)).delay_s == 0.02


def test_make_controller_wraps_only_with_a_delay(grub_arm):
    plain = make_controller("four-state", grub_arm)
    assert isinstance(plain, DecoupledLinearMpc)
    comp = make_controller("four-state", grub_arm, settings=MpcSettings(delay_s=0.02))
    assert isinstance(comp, DelayCompensated) and comp.name == "four-state" and comp.delay_s == 0.02
    do = make_controller("four-state-do", grub_arm, settings=MpcSettings(delay_s=0.02))
    # the observer sees the measured state, the controller inside it the prediction
    assert isinstance(do, OffsetFree) and isinstance(do.controller, DelayCompensated)
    assert do.name == "four-state-do"


# ---------------------------------------------------------------------- predictors
def _piecewise_ivp(f, x0, commands, durations):
    """x after holding each command for its duration, by scipy's DOP853 at tight tolerances."""
    x = np.asarray(x0, float)
    for u, d in zip(commands, durations, strict=True):
        x = solve_ivp(lambda _t, y, u=u: f(y, u), (0.0, d), x, method="DOP853", rtol=1e-12, atol=1e-12).y[:, -1]
    return x


def test_coupled_prediction_matches_an_adaptive_integration(cache):
    """The compiled RK4 prediction over a fractional schedule (6.5 periods) against scipy's DOP853 on the
    same model: RK4 at h = 1/1200 s has global error O(h⁴); over 21.7 ms from a moving, gravity-loaded
    state that is below 1e-6 rad and 1e-4 rad/s (measured 5e-8 rad, 7e-6 rad/s: the stiff wrist mode, |λ|·h ≈ 0.6)."""
    pieces = delay_pieces(6.5 * DT, DT)
    durations = [d for _, d in pieces]
    model = CoupledDelayModel(ARM, 0.0, durations, cache_dir=cache)
    dyn = ArmDynamics(ARM)
    rng = np.random.default_rng(4)
    q = settled_configuration(ARM, POSE1)
    v = rng.normal(0.0, 0.5, ARM.n_joints)
    p = rng.uniform(20.0, 80.0, 10)
    commands = rng.uniform(10.0, 100.0, (len(pieces), 10))
    tau = rng.normal(0.0, 0.2, ARM.n_joints)
    est = StateEstimate(1.0, q, v, p)
    got = model.predict(est, commands, durations, POSE1, tau)

    def f(x, u):
        xdot = dyn.xdot(x, u)
        n = ARM.n_joints
        import pinocchio as pin

        m = ARM.model()
        M = pin.crba(m, m.createData(), x[:n])
        xdot[n:2 * n] += np.linalg.solve(M, tau)   # the known external torque, through M⁻¹
        return xdot

    want = _piecewise_ivp(f, est.state_vector(), commands, durations)
    assert got.t_s == pytest.approx(1.0 + 6.5 * DT)
    np.testing.assert_allclose(got.q_rad, want[:ARM.n_joints], atol=1e-6, rtol=0)
    np.testing.assert_allclose(got.v_rad_s, want[ARM.n_joints:2 * ARM.n_joints], atol=1e-4, rtol=0)
    np.testing.assert_allclose(got.p_kpa, want[2 * ARM.n_joints:], atol=1e-6, rtol=0)


def test_four_state_prediction_is_the_exact_hold_of_its_model(grub_arm):
    """JointDelayModel (exact zero-order hold) against DOP853 of the joint's paper model, with the
    model's gravity feed-forward torque as its known disturbance."""
    from nmpc_arm.dynamics import joint_linear_model

    ctrl = make_controller("four-state-gff", grub_arm, settings=MpcSettings(delay_s=4.5 * DT))
    pieces = ctrl.pieces
    durations = [d for _, d in pieces]
    goal = np.radians([30.0])
    est = StateEstimate(0.0, np.radians([10.0]), np.array([0.4]), np.array([60.0, 20.0]))
    commands = np.array([[70.0, 15.0], [75.0, 10.0], [80.0, 5.0], [82.0, 3.0], [84.0, 2.0]])
    got = ctrl.model.predict(est, commands, durations, goal, np.zeros(1))
    inner = ctrl.inner
    inertia = inner.model_terms.inertia_diag(goal)[0]
    A, B = joint_linear_model(grub_arm.joints[0], inertia, q_lin_rad=goal[0])
    w = -inner.model_terms.gravity(est.q_rad)[0]
    x0 = np.array([0.4, math.radians(10.0), 60.0, 20.0])
    want = _piecewise_ivp(lambda x, u: A @ x + B @ u + np.array([w / inertia, 0, 0, 0]), x0, commands, durations)
    np.testing.assert_allclose([got.v_rad_s[0], got.q_rad[0], *got.p_kpa], want, atol=1e-9, rtol=0)


def test_two_state_prediction_is_the_exact_hold_of_its_impedance_model(grub_arm):
    """ImpedanceDelayModel against DOP853 of I q̈ = K (θ − q) − k_d q̇ with θ the virtual angle of each
    command (TwoStateMpc's map: the bladder torque at q = 0 equals k_s(θ)·θ), a known external torque
    shifting θ, pressures taken at once (the last command)."""
    from nmpc_arm.control.two_state import invert_stiffness_torque
    from nmpc_arm.pneumatics import joint_torque

    ctrl = make_controller("two-state-torque", grub_arm, settings=MpcSettings(delay_s=3.25 * DT))
    ctrl.set_disturbance(np.array([0.05]))
    durations = [d for _, d in ctrl.pieces]
    goal = np.radians([-20.0])
    est = StateEstimate(0.0, np.radians([5.0]), np.array([-0.3]), np.array([40.0, 45.0]))
    commands = np.array([[40.0, 50.0], [38.0, 55.0], [36.0, 60.0], [34.0, 65.0]])
    got = ctrl.model.predict(est, commands, durations, goal, np.zeros(1))
    joint = grub_arm.joints[0]
    inertia = ctrl.inner.model_terms.inertia_diag(goal)[0]
    K, kd = joint.stiffness_nm_per_rad(goal[0]), joint.kd_nms_per_rad
    thetas = [[invert_stiffness_torque(joint, joint_torque(joint, 0.0, 0.0, *u) + 0.05)] for u in commands]

    def f(x, theta):
        return np.array([(K * (theta[0] - x[1]) - kd * x[0]) / inertia, x[0]])

    want = _piecewise_ivp(f, np.array([-0.3, math.radians(5.0)]), thetas, durations)
    np.testing.assert_allclose([got.v_rad_s[0], got.q_rad[0]], want, atol=1e-9, rtol=0)
    np.testing.assert_array_equal(got.p_kpa, commands[-1])


# ---------------------------------------------------------------------- closed loop: the shifted run
def _linear_grub():
    """The grub with a linear stiffness and no gravity: the four-state model is exact for it."""
    arm = grub()
    joint = dataclasses.replace(arm.joints[0], k_stiff_quad_nm_per_rad3=0.0)
    return dataclasses.replace(arm.with_joints([joint]), gravity_m_s2=(0.0, 0.0, 0.0))


def _ideal_plant(dt_s):
    """The ideal plant with a valve that never saturates: its pressure loop is then the first-order model
    (pressure_loop docstring), up to the PID being evaluated once per plant step (an O(dt_s) error)."""
    return PlantConfig(dt_s=dt_s, pressure_loop=PressureLoopConfig(max_rate_kpa_per_s=1e7))


def _shift_runs(params, name, settings_cls, delay_s, duration_s, goal, x0, plant_dt_s, cache, **fields):
    """(the run logs of the undelayed loop, of the delayed compensated loop, of the delayed uncompensated
    loop), oracle estimator, no noise, the controller's model = the plant's arm; fields: further settings."""
    out = []
    for plant_delay, ctrl_delay in ((0.0, 0.0), (delay_s, delay_s), (delay_s, 0.0)):
        extra = {"cache_dir": cache, **fields} if settings_cls is not MpcSettings else {}
        ctrl = make_controller(name, params, settings=settings_cls(delay_s=ctrl_delay, **extra))
        log = run_closed_loop(params, ctrl, GoalSchedule.constant(goal),
                              RunConfig(duration_s=duration_s, plant=_ideal_plant(plant_dt_s),
                                        command_delay_s=plant_delay, progress=False),
                              estimator=None, x0=x0, supervisor=None)
        assert not log["fallback_used"].any()
        out.append(log)
    return out


def _command_gap(logs, ticks):
    ref, comp, unc = logs
    return (comp["u_cmd_kpa"][:ticks] - ref["u_cmd_kpa"][:ticks],
            np.max(np.abs(unc["u_cmd_kpa"][:ticks] - ref["u_cmd_kpa"][:ticks])))


def _assert_shifted(runs_h, runs_h2, delay_s, ticks):
    """The compensated delayed loop is the undelayed one shifted by delay_s: the same commands tick by tick,
    and the plant state at t + delay_s is the undelayed one at t. With a perfect model the only
    difference left is the plant's own integration error (first order in its step): halving the plant
    step halves it (Richardson: 2·D(h/2) − D(h) is O(h²)), so it vanishes with the plant step; it is
    also at least 100× below what the delay does to an uncompensated controller."""
    d_h, unc_h = _command_gap(runs_h, ticks)
    d_h2, _ = _command_gap(runs_h2, ticks)
    e_h, e_h2 = np.max(np.abs(d_h)), np.max(np.abs(d_h2))
    assert 0.4 < e_h2 / e_h < 0.6
    assert np.max(np.abs(2.0 * d_h2 - d_h)) < 0.1 * e_h
    assert e_h < 1e-2 * unc_h
    m = round(delay_s / DT)
    if abs(m * DT - delay_s) < 1e-12:                     # whole periods: the states on the tick grid too
        ref, comp = runs_h2[0]["q_true_rad"], runs_h2[1]["q_true_rad"]
        n = len(ref) - m
        gap = np.max(np.abs(comp[m:m + n] - ref[:n]))
        unc = np.max(np.abs(runs_h2[2]["q_true_rad"][m:m + n] - ref[:n]))
        assert gap < 1e-2 * unc


@pytest.mark.parametrize("periods", [6, 2.5])
def test_four_state_compensated_loop_is_the_undelayed_loop_shifted(periods, cache):
    arm = _linear_grub()
    delay = periods * DT
    x0 = np.array([0.0, 0.0, 50.0, 50.0])   # at rest, both bladders at 50 kPa: no pressure limit active
    goal = np.radians([10.0])
    runs = [_shift_runs(arm, "four-state", MpcSettings, delay, 1.0, goal, x0, h, cache)
            for h in (1.0 / 1200.0, 1.0 / 2400.0)]
    _assert_shifted(*runs, delay, 300)


def _arm_start():
    """King Louie settled at pose 1, bladders at the static pressures about 50 kPa (no limit active), so the
    coupled controllers' QPs change no active set during a small step (an active-set change is a jump
    of the command, which would turn a difference in the last digits into a one-tick difference)."""
    q = settled_configuration(ARM, POSE1)
    p = ArmDynamics(ARM).static_pressures(q, 50.0)
    return np.concatenate([q, np.zeros(ARM.n_joints), p])


# The iterated solvers converged far below the plant's integration error (their default tolerances,
# 1e-4, would leave a solver error of that size that does not shrink with the plant step).
_TIGHT = {"nmpc-sqp": {"tol_kpa": 1e-9, "tol_defect_rad_s2": 1e-9, "max_iterations": 50,
                       "time_budget_s": float("inf")},
          "nmpc": {"solver_options": {"ipopt": {"tol": 1e-11, "acceptable_tol": 1e-11}}}}


@pytest.mark.slow
@pytest.mark.parametrize("name, settings_cls, duration_s", [("nmpc-rti", RtiSettings, 0.5),
                                                            ("nmpc-sqp", SqpSettings, 0.3),
                                                            ("nmpc", NmpcSettings, 0.15)])
def test_coupled_compensated_loop_is_the_undelayed_loop_shifted(name, settings_cls, duration_s, cache):
    delay = 6 * DT
    goal = POSE1 + np.radians(3.0)
    runs = [_shift_runs(ARM, name, settings_cls, delay, duration_s, goal, _arm_start(), h, cache,
                        **_TIGHT.get(name, {}))
            for h in (1.0 / 1200.0, 1.0 / 2400.0)]
    _assert_shifted(*runs, delay, round(duration_s / DT) - 6)


# ---------------------------------------------------------------------- identification
def _fopdt_samples(delay_s, alpha, n=400, fine=40):
    """Commands (n,) at 300 Hz with a step at sample 100 and the pressure of Ṗ = α(Pd(t − d) − P)
    sampled with them, simulated exactly on a grid 40× finer (d a multiple of that grid)."""
    h = DT / fine
    u = np.where(np.arange(n) >= 100, 60.0, 10.0)
    lag = int(round(delay_s / h))
    u_fine = np.concatenate([np.full(lag, u[0]), np.repeat(u, fine)])[:n * fine]
    p, e = np.empty(n * fine + 1), math.exp(-alpha * h)
    p[0] = 10.0
    for i, ui in enumerate(u_fine):
        p[i + 1] = e * p[i] + (1.0 - e) * ui
    return u, p[::fine][:n], lag * h


@pytest.mark.parametrize("delay_s", [0.0, 0.0123, 0.02, 0.0451])
def test_identify_delay_recovers_a_fractional_delay(delay_s):
    u, p, true_delay = _fopdt_samples(delay_s, 15.0)
    fit = identify_delay(u, p, DT)
    assert fit.delay_s == pytest.approx(true_delay, abs=1e-9)
    assert fit.alpha_per_s == pytest.approx(15.0, rel=1e-9)
    assert fit.gain == pytest.approx(1.0, rel=1e-9)


def test_identify_delay_needs_a_step_in_the_window():
    u, p, _ = _fopdt_samples(0.01, 15.0)
    with pytest.raises(ParameterError, match="u_kpa"):
        identify_delay(np.full_like(u, 10.0), p, DT)
    with pytest.raises(ParameterError, match="u_kpa"):
        identify_delay(u, p, DT, max_delay_s=0.5)     # the step at sample 100 is before the window


# ---------------------------------------------------------------------- the experiments' option
def test_controller_delay_option_reaches_the_trials_settings(arm_models):
    """--controller-delay-ms: the experiments' trials carry settings.delay_s [s]; without it, at 0 and with
    'auto' on the ideal plant, which has no delay, they carry no settings, so undelayed trials keep their
    ids."""
    from nmpc_arm.cli import build_parser
    from nmpc_arm.commands._common import experiment_config
    from nmpc_arm.experiments.compare import CompareConfig, _side_trials
    from nmpc_arm.experiments.multi_step import MultiStepConfig, multi_step_trials

    arm, models = arm_models
    for argv, want in ((["multi-step", "--controller-delay-ms", "21.5"], {"delay_s": 0.0215}), (["multi-step"], {}),
                       (["multi-step", "--controller-delay-ms", "auto"], {})):
        args = build_parser().parse_args(argv)
        config = experiment_config(args, MultiStepConfig, ("four-state", "nmpc-rti"), true_params=arm)
        assert all(dict(t.settings) == want for t in multi_step_trials(config, arm, models))
    config = CompareConfig(controller_delay_s=0.02)
    for trials in _side_trials("nmpc-rti-do", config, arm, models, 0):
        assert trials and all(dict(t.settings) == {"delay_s": 0.02} for t in trials)
    for bad in ("-1", "nan", "sometimes"):
        with pytest.raises(SystemExit):
            build_parser().parse_args(["multi-step", "--controller-delay-ms", bad])


def test_auto_controller_delay_on_the_hardware_plant_is_its_transport_delay_and_a_period():
    """'auto' on the hardware plant: the identified command→pressure delay + one control period. The
    identified delay is the plant's transport delays (tube + actuation, 17.5 ms, pure dead time) plus the
    valve's and the PID's lag, a few ms (measured 3.6–4.1 ms; bounded here by 0 and 6 ms)."""
    from nmpc_arm.actuator.profile import with_profile
    from nmpc_arm.control.settings import DT_CONTROL_S
    from nmpc_arm.errors import ParameterError
    from nmpc_arm.experiments.setup import resolve_controller_delay

    hw = with_profile(ARM, "hardware")
    transport = hw.hardware.delay.tube_s + hw.hardware.delay.actuation_s
    auto = resolve_controller_delay("auto", hw)
    assert transport + DT_CONTROL_S < auto < transport + DT_CONTROL_S + 0.006
    assert resolve_controller_delay("auto", ARM) == 0.0
    assert resolve_controller_delay(0.02, hw) == 0.02
    with pytest.raises(ParameterError, match="controller_delay_s"):
        resolve_controller_delay(-0.01, hw)


def test_plant_delays_identified_from_a_step():
    """The ideal plant has no delay and its unsaturated pressure loop is the first-order model with kp = α
    (pressure_loop docstring): the fit finds 0 ms and each joint's α (within the 1/1200 s PID sampling and
    the 0.5 1/s leak). On the hardware profile the actuation delay (10 ms, before the PID) is a pure shift
    of the response (actuator/delay.py; the tube delay is not: it sits inside the PID's loop): the delay
    found with it minus the one found without it is its 10 ms, within 0.1 ms (measured ±0.01 ms: the fit
    of a response that is not exactly first order, with fractional sample shifts)."""
    from nmpc_arm.actuator.profile import with_profile
    from nmpc_arm.delay_id import plant_delay_fits

    for fit, joint in zip(plant_delay_fits(ARM), ARM.actuated_joints(), strict=True):
        assert abs(fit.delay_s) < 1e-4
        assert fit.alpha_per_s == pytest.approx(joint.alpha_per_s, rel=0.02)
    hw = with_profile(ARM, "hardware")
    delay = hw.hardware.delay
    plain = dataclasses.replace(hw, hardware=dataclasses.replace(hw.hardware,
                                                                 delay=dataclasses.replace(delay, actuation_s=0.0)))
    with_it = [f.delay_s for f in plant_delay_fits(hw)]
    without = [f.delay_s for f in plant_delay_fits(plain)]
    assert min(with_it) > delay.tube_s + delay.actuation_s            # the transport delays are dead time
    np.testing.assert_allclose(np.subtract(with_it, without), delay.actuation_s, atol=1e-4)


def test_the_default_coupled_column_is_the_offset_free_rti():
    from nmpc_arm.control.registry import DEFAULT_COUPLED
    from nmpc_arm.experiments.compare import DEFAULT_CONTROLLERS, CompareConfig

    assert DEFAULT_COUPLED == "nmpc-rti-do"
    assert CompareConfig().column("coupled") == "nmpc-rti-do" and CompareConfig().column("decoupled") == "four-state"
    assert CompareConfig(controllers=("four-state", "nmpc-rti")).column("coupled") == "nmpc-rti"
    assert CompareConfig(coupled="nmpc-rti").column("coupled") == "nmpc-rti"
    assert DEFAULT_CONTROLLERS == ("four-state", "nmpc-rti", "four-state-do", "nmpc-rti-do")
