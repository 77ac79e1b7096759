"""The safety supervisor on the 'hardware' plant profile (compressible bladders, ISO 6358 valves, delays):
its pressure_mismatch reference is the valve model of actuator.reference, so healthy runs across the
workspace (two robots, three controllers, a payload change) never leave ok, while a pressure sensor stuck at
zero, a frozen pressure sensor and a stuck valve still stop the arm.

Faults start at FAULT_S = 0.1 s; ticks at 300 Hz; the robot the runner sees is the hardware one
(with_profile(preset, 'hardware')), the controllers hold the identified ideal model.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from _faults import FaultyRobot, FrozenPressure, StuckChannel, StuckValve

from nmpc_arm.actuator.profile import with_profile
from nmpc_arm.actuator.reference import HardwarePressureModel
from nmpc_arm.control.registry import make_controller
from nmpc_arm.errors import ParameterError
from nmpc_arm.estimation import default_estimator
from nmpc_arm.experiments.setup import MULTI_STEP_POSE_DEG
from nmpc_arm.models import model_params
from nmpc_arm.params import preset
from nmpc_arm.plant import robot_plant_config
from nmpc_arm.robot import SimulatedRobot
from nmpc_arm.runner import GoalSchedule, PayloadEvent, run_robot_loop
from nmpc_arm.safety import SupervisorSettings

FAULT_S = 0.1
WIDE_POSE_DEG = (-30.0, 70.0, -50.0, 90.0, 50.0)   # far from MULTI_STEP_POSE_DEG, near the joint limits


def hardware(arm: str):
    return with_profile(preset(arm), "hardware")


def hardware_without_leak(arm: str):
    params = hardware(arm)
    return replace(params, hardware=params.hardware.without("leak"))


def run(arm: str, controller: str, goal_deg, duration_s: float, fault=None, payload=()):
    truth = hardware(arm)
    model, _ = model_params("identified", preset(arm))
    robot = SimulatedRobot(truth, robot_plant_config(truth), seed=0)
    robot = robot if fault is None else FaultyRobot(robot, fault)
    return run_robot_loop(robot, make_controller(controller, model), GoalSchedule.constant(np.radians(goal_deg)),
                          duration_s, estimator=default_estimator(truth), period_s=1.0 / 300.0,
                          payload_events=payload)


def transitions(log) -> list[tuple[int, str, str]]:
    mode, reason = log["supervisor_mode"], log["supervisor_reason"]
    out = [(0, str(mode[0]), str(reason[0]))] if str(mode[0]) != "ok" else []
    return out + [(k, str(mode[k]), str(reason[k])) for k in range(1, len(mode)) if mode[k] != mode[k - 1]]


# --------------------------------------------------------------------------- the reference model

def test_the_valve_model_closes_a_small_step_first_order_with_1_over_alpha_after_the_delays():
    """The inner PID is tuned so that a small step at tune_kpa, mid-stroke, closes with the time constant
    1/(s·α), s its bandwidth_scale (actuator.pid; the grub's GRUB_PID: s = 0.2): a 0.05 kPa step from
    50 kPa at rest is P(t) = 50 + 0.05·(1 − e^(−s·α(t − d))) after the delay d = actuation_s + tube_s, and
    exactly 50 before it."""
    params = hardware_without_leak("grub")
    model = HardwarePressureModel(params)
    hw = params.hardware
    d = hw.delay.actuation_s + hw.delay.tube_s
    alpha = hw.pid.bandwidth_scale * params.joints[0].alpha_per_s
    assert hw.pid.tune_kpa == 50.0 and d > 0.0 and hw.pid.bandwidth_scale == 0.2
    p0, u = np.full(2, 50.0), np.full(2, 50.05)
    model.reset(0.0, p0, p0)
    t = np.arange(1, 151) / 300.0
    p = np.array([model.advance(tk, u, np.zeros(1), np.zeros(1))[0] for tk in t])
    before = t <= d - 1.0 / 300.0
    np.testing.assert_allclose(p[before], 50.0, rtol=0, atol=1e-9)
    after = t > d
    expected = 50.0 + 0.05 * (1.0 - np.exp(-alpha * (t[after] - d)))
    # explicit Euler substeps (α·h = 0.0075: ≈ 0.4 % of the transient) and the flow's curvature over the step
    np.testing.assert_allclose(p[after], expected, rtol=0, atol=2e-4)


def test_a_closed_bladder_compressed_by_the_joint_keeps_p_v_to_the_n_constant():
    """The pumping term alone (spool shut: kp = 0): a closed bladder whose joint moves keeps P_abs·V^n
    constant (actuator.bladder, polytropic); the joint turns 0.05 rad at 0.5 rad/s, the bladder that
    opens with q loses pressure, the other gains it."""
    params = hardware_without_leak("grub")
    model = HardwarePressureModel(params)
    model.kp = np.zeros(2)                      # spool shut: a closed bladder
    n = params.hardware.bladder.polytropic_n
    p0 = np.full(2, 40.0)
    model.reset(0.0, p0, p0)
    v = 0.5   # rad/s for 0.1 s: q from 0 to 0.05 rad
    q = 0.0
    for k in range(1, 31):
        model.advance(k / 300.0, p0, np.array([q]), np.array([v]))
        q += v / 300.0
    geom = model.geom
    vol0, vol1 = geom.volume_m3(np.zeros(2)), geom.volume_m3(np.full(2, q))
    atm = 101.325
    expected = (p0 + atm) * (vol0 / vol1) ** n - atm
    np.testing.assert_allclose(model.p_kpa, expected, rtol=0, atol=0.02 * np.abs(expected - p0).max())


# --------------------------------------------------------------------------- healthy runs never trip

HEALTHY = [
    ("grub", "four-state", (30.0,), ()),
    ("grub", "nmpc-rti", (-60.0,), ()),
    ("king_louie_arm", "four-state", MULTI_STEP_POSE_DEG, ()),
    ("king_louie_arm", "nmpc-rti", WIDE_POSE_DEG, ()),
    ("king_louie_arm", "four-state", WIDE_POSE_DEG, (PayloadEvent(0.6, 0.2),)),
]


@pytest.mark.slow
@pytest.mark.parametrize("arm, controller, goal, payload", HEALTHY)
def test_a_healthy_hardware_run_never_leaves_ok(arm, controller, goal, payload):
    log = run(arm, controller, goal, 1.5, payload=payload)
    assert transitions(log) == []
    assert str(log["error"]) == ""


# --------------------------------------------------------------------------- faults still trip

@pytest.mark.slow
@pytest.mark.parametrize("fault", [StuckChannel(FAULT_S, channel=6), StuckValve(FAULT_S, channel=6)],
                         ids=["stuck-at-zero", "stuck-valve"])
def test_a_pressure_fault_on_the_hardware_arm_holds_then_vents_on_pressure_mismatch(fault):
    """Elbow P0 (channel 6) fills towards the saturated command of the multi-step pose; the fault makes the
    reading and the valve model part by 30 kPa at the physical fill rate (≈ 70 kPa/s: within 0.5 s); the
    hold comes 0.25 s after that, the vent 0.5 s later."""
    s = SupervisorSettings()
    log = run("king_louie_arm", "four-state", MULTI_STEP_POSE_DEG, 2.0, fault=fault)
    tr = transitions(log)
    assert [(m, r) for _, m, r in tr] == [("hold", "pressure_mismatch"), ("vent", "pressure_mismatch")], tr
    hold_s, vent_s = tr[0][0] / 300.0, tr[1][0] / 300.0
    assert FAULT_S + s.mismatch_after_s < hold_s <= FAULT_S + 0.5 + s.mismatch_after_s
    assert vent_s - hold_s == pytest.approx(s.vent_after_s, abs=1.5 / 300.0)


@pytest.mark.slow
def test_a_frozen_pressure_sensor_on_the_hardware_arm_is_stale_then_an_error_and_vents():
    """Every pressure reading repeats its last value from FAULT_S on: the estimator's freeze check makes the
    pressure channels stale (hold at FAULT_S + stale_after_s + its detection window) and then raises
    SensorError; the supervisor vents vent_after_s after the hold."""
    s = SupervisorSettings()
    log = run("king_louie_arm", "four-state", MULTI_STEP_POSE_DEG, 1.5, fault=FrozenPressure(FAULT_S))
    tr = transitions(log)
    assert [(m, r) for _, m, r in tr] == [("hold", "stale"), ("vent", "sensor_error")], tr
    hold_s, vent_s = tr[0][0] / 300.0, tr[1][0] / 300.0
    assert FAULT_S + s.stale_after_s <= hold_s < FAULT_S + 0.25
    assert vent_s - hold_s == pytest.approx(s.vent_after_s, abs=1.5 / 300.0)


def test_the_valve_model_needs_an_arm_with_a_hardware_table():
    with pytest.raises(ParameterError, match="params.hardware"):
        HardwarePressureModel(preset("grub"))
