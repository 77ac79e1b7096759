"""The one multi-rate closed loop every experiment runs: robot → readings → estimator → controller.

run_robot_loop drives any nmpc_arm.robot.Robot (a hardware driver, or the simulator SimulatedRobot:
Plant + Sensors) through its five names only (params, time_s, send_command, poll, wait_until);
run_closed_loop is run_robot_loop on a SimulatedRobot. docs/hardware.md: writing a driver.

Timeline (controller period T_c = controller.dt_s, an integer multiple of the plant step):
at each tick t_k = k·T_c the estimator gets every reading delivered by t_k (a reading taken at t is
delivered at t + its sensor's latency), the controller steps on the estimate and the goal in force,
and its command is applied
  - 'none':       at t_k (no delay),
  - 'period':     at t_k + T_c (one control period late, as a controller that publishes its
                  result at the next tick),
  - 'solve_time': at t_k + the measured wall time of the step (as on hardware; this makes the run
                  depend on the machine's speed, so it is not bit-for-bit repeatable).
Commands are held between applications. Between ticks the robot waits (wait_until) for each payload
event and delayed command and applies it; the simulator's plant steps at its own rate (a timed action
acts at the first plant step at or after its time; one that falls on the next tick acts after that
tick's controller step) and its sensors sample at their rates. Every command sent has passed
robot.check_command (shape, finite, within [p_min, p_max]).

``estimator=None`` is an ORACLE for tests and debugging: the controller receives the robot's true
q, v, p (never degraded; simulator only, robot.truth()). Real experiments pass an Estimator
(nmpc_arm.estimation).
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from .control.base import Controller, check_estimate, check_goal
from .errors import NmpcArmError, ParameterError, SensorError, ShapeError, check_vector
from .params import ArmParams
from .plant import PlantConfig
from .robot import Robot, SimulatedRobot, SupportsPayload, SupportsReadingsLog, SupportsTruth, check_command
from .runlog import RunLog
from .sensors import SensorConfig
from .signals import AccelReading, MocapReading, PressureReading, StateEstimate

COMMAND_DELAYS = ("none", "period", "solve_time")


@dataclass(frozen=True)
class GoalSchedule:
    """Piecewise-constant goals: goals_rad[i] (na,) holds from times_s[i] [s] (ascending, first 0)."""

    times_s: tuple[float, ...]
    goals_rad: tuple[tuple[float, ...], ...]

    def __post_init__(self) -> None:
        times = tuple(float(t) for t in self.times_s)
        goals = tuple(tuple(float(g) for g in np.atleast_1d(row)) for row in self.goals_rad)
        if not times or len(times) != len(goals):
            raise ShapeError("goals_rad", (len(goals),), f"({len(times)},) — one goal per time, at least one")
        if (
            times[0] != 0.0
            or any(b <= a for a, b in zip(times, times[1:], strict=False))
            or not all(map(math.isfinite, times))
        ):
            raise ParameterError(
                "times_s", times, "finite, strictly ascending, starting at 0", "GoalSchedule"
            )
        if len({len(g) for g in goals}) != 1:
            raise ShapeError("goals_rad", (len(goals), [len(g) for g in goals]), "(K, na)")
        object.__setattr__(self, "times_s", times)
        object.__setattr__(self, "goals_rad", goals)

    @staticmethod
    def constant(goal_rad: Sequence[float]) -> GoalSchedule:
        return GoalSchedule((0.0,), (tuple(np.atleast_1d(goal_rad)),))

    def validate(self, params: ArmParams) -> None:
        """Each goal finite, of shape (na,), within joint limits (control.base.check_goal)."""
        for g in self.goals_rad:
            check_goal(params, np.asarray(g))

    def at(self, t_s: float) -> np.ndarray:
        """Goal (na,) in force at t_s [s]."""
        i = int(np.searchsorted(self.times_s, t_s + 1e-12, side="right")) - 1
        return np.array(self.goals_rad[max(i, 0)])


@dataclass(frozen=True)
class PayloadEvent:
    """At t_s [s] the gripper holds mass_kg [kg] (0: release)."""

    t_s: float
    mass_kg: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.t_s) and self.t_s >= 0.0):
            raise ParameterError("t_s", self.t_s, "finite and >= 0", "PayloadEvent")
        if not (math.isfinite(self.mass_kg) and self.mass_kg >= 0.0):
            raise ParameterError("mass_kg", self.mass_kg, "finite and >= 0", "PayloadEvent")


@dataclass(frozen=True)
class RunConfig:
    """duration_s [s]; command_delay: one of COMMAND_DELAYS; plant: PlantConfig; sensors: None for
    default_sensor_config(params); progress: stderr progress bar (None: on for runs >= 20 s)."""

    duration_s: float
    command_delay: str = "none"
    plant: PlantConfig = field(default_factory=PlantConfig)
    sensors: SensorConfig | None = None
    progress: bool | None = None

    def __post_init__(self) -> None:
        _check_timing(self.duration_s, self.command_delay, "RunConfig")


def _check_timing(duration_s: float, command_delay: str, where: str) -> None:
    if not (math.isfinite(duration_s) and duration_s > 0.0):
        raise ParameterError("duration_s", duration_s, "finite and > 0", where)
    if command_delay not in COMMAND_DELAYS:
        raise ParameterError("command_delay", command_delay, f"one of {COMMAND_DELAYS}", where)


class _Progress:
    def __init__(self, total: int, enabled: bool) -> None:
        self.total, self.enabled, self.last = total, enabled, -1

    def update(self, k: int, t_s: float) -> None:
        if not self.enabled:
            return
        pct = int(100 * k / self.total)
        if pct != self.last:
            self.last = pct
            bar = "#" * (pct // 4)
            print(
                f"\rrun [{bar:<25}] {pct:3d}% t = {t_s:.2f} s",
                end="" if pct < 100 else "\n",
                file=sys.stderr,
                flush=True,
            )


def info_arrays(infos: Sequence[dict]) -> dict[str, np.ndarray]:
    """ControlStep.info entries as log arrays 'info_<key>' (T, ...): every key whose values are numbers or
    numeric arrays of one shape; ticks without the key get NaN. Other entries (text, nested) are skipped."""
    out: dict[str, np.ndarray] = {}
    keys = {k for info in infos for k in info}
    for key in sorted(keys):
        vals = [info.get(key) for info in infos]
        arrays = []
        for v in vals:
            if v is None:
                arrays.append(None)
                continue
            a = np.asarray(v)
            if a.dtype.kind not in "biuf":
                arrays = []
                break
            arrays.append(a.astype(float))
        shapes = {a.shape for a in arrays if a is not None}
        if not arrays or len(shapes) != 1:
            continue
        shape = shapes.pop()
        out[f"info_{key}"] = np.stack([a if a is not None else np.full(shape, np.nan) for a in arrays])
    return out


def run_closed_loop(
    params: ArmParams,
    controller: Controller,
    goals: GoalSchedule,
    config: RunConfig,
    *,
    estimator=None,
    payload_events: Sequence[PayloadEvent] = (),
    x0: np.ndarray | None = None,
    seed: int = 0,
) -> RunLog:
    """Run the closed loop on the simulator for config.duration_s and log every signal (nmpc_arm.runlog).

    params: the TRUE arm the plant simulates (the controller may hold other parameters).
    goals: GoalSchedule of the actuated joints. estimator: an Estimator, or None for the oracle
    (true state; see module docstring). x0 (nx,): initial plant state (default at rest, q = 0,
    p = 0). seed: all randomness (sensor noise, dropouts, plant disturbance) derives from it.
    A SensorError raised by the estimator propagates with the tick time added as a note.
    run_robot_loop on a SimulatedRobot(params, config.plant, config.sensors, seed, x0=x0).
    """
    goals.validate(params)
    dt = config.plant.dt_s
    per_tick = controller.dt_s / dt
    if not (per_tick >= 1.0 - 1e-9 and abs(per_tick - round(per_tick)) < 1e-6):
        raise ParameterError(
            "controller.dt_s",
            controller.dt_s,
            f"an integer multiple of the plant step {dt:.6g} s",
            "run_closed_loop",
        )
    robot = SimulatedRobot(params, config.plant, config.sensors, seed, x0=x0)
    return run_robot_loop(
        robot,
        controller,
        goals,
        config.duration_s,
        estimator=estimator,
        command_delay=config.command_delay,
        payload_events=payload_events,
        progress=config.progress,
        period_s=int(round(per_tick)) * dt,
    )


def run_robot_loop(
    robot: Robot,
    controller: Controller,
    goals: GoalSchedule,
    duration_s: float,
    *,
    estimator,
    command_delay: str = "none",
    payload_events: Sequence[PayloadEvent] = (),
    initial_state: StateEstimate | None = None,
    progress: bool | None = None,
    period_s: float | None = None,
) -> RunLog:
    """Run the closed loop on any Robot (nmpc_arm.robot) for duration_s [s]; log every signal.

    Run time 0 is robot.time_s() at the call (t0): goals and payload_events are relative to it;
    ticks are due at t0 + k·period_s (period_s: default controller.dt_s; the simulator's grid
    multiple from run_closed_loop); the estimator, the controller and the log see the robot's clock.
    estimator: an Estimator, or None for the oracle (the robot's truth(); simulator only).
    command_delay: one of COMMAND_DELAYS. payload_events: only for a robot with set_payload.
    initial_state: the state the run starts from (at rest; its p_kpa also taken as the command in
    force); None: the robot's truth() (simulator); a robot without truth() needs one.
    Every command passes check_command (shape, finite, within limits) before it is sent; a
    SensorError raised by the estimator propagates with the tick time added as a note.
    Log keys of nmpc_arm.runlog; without truth() the *_true_* columns are NaN, payload_kg is NaN,
    limit_violations 0 (no command outside the limits is ever sent), dt_plant_s NaN, seed -1.
    """
    _check_timing(duration_s, command_delay, "run_robot_loop")
    if not isinstance(robot, Robot):
        raise ParameterError("robot", type(robot).__name__, "an nmpc_arm.robot.Robot", "run_robot_loop")
    params = robot.params
    goals.validate(params)
    period = float(controller.dt_s if period_s is None else period_s)
    if not (math.isfinite(period) and period > 0.0):
        raise ParameterError("period_s", period_s, "finite and > 0 [s]", "run_robot_loop")
    has_truth = isinstance(robot, SupportsTruth)
    if estimator is None and not has_truth:
        raise ParameterError("estimator", None, "an Estimator: the oracle needs the robot's truth()", "run_robot_loop")
    events = sorted(payload_events, key=lambda e: e.t_s)
    if events and not isinstance(robot, SupportsPayload):
        raise ParameterError(
            "payload_events",
            tuple(events),
            "none for a robot without set_payload (a real payload is physical: docs/hardware.md)",
            "run_robot_loop",
        )
    n, na, nb = params.n_joints, params.n_actuated, 2 * params.n_actuated
    ticks = int(math.ceil(duration_s / controller.dt_s - 1e-9))

    log = {
        "t_s": np.zeros(ticks),
        "q_true_rad": np.full((ticks, n), np.nan),
        "v_true_rad_s": np.full((ticks, n), np.nan),
        "p_true_kpa": np.full((ticks, nb), np.nan),
        "q_est_rad": np.zeros((ticks, n)),
        "v_est_rad_s": np.zeros((ticks, n)),
        "p_est_kpa": np.zeros((ticks, nb)),
        "degraded": np.zeros(ticks, dtype=bool),
        "goal_rad": np.zeros((ticks, na)),
        "u_cmd_kpa": np.zeros((ticks, nb)),
        "u_applied_kpa": np.zeros((ticks, nb)),
        "p_meas_kpa": np.full((ticks, nb), np.nan),
        "solve_time_s": np.zeros(ticks),
        "iterations": np.zeros(ticks, dtype=np.int64),
        "fallback_used": np.zeros(ticks, dtype=bool),
        "payload_kg": np.full(ticks, np.nan),
        "limit_violations": np.zeros(ticks, dtype=np.int64),
    }
    status: list[str] = []
    infos: list[dict] = []
    polled: list[tuple[float, object]] = []  # (poll time, reading): the log of a robot without readings_log

    def poll() -> list:
        readings = robot.poll()
        t_poll = robot.time_s()
        polled.extend((t_poll, r) for r in readings)
        return readings

    t0 = robot.time_s()
    if initial_state is None:
        if not has_truth:
            raise ParameterError(
                "initial_state", None, "the state the run starts from (the robot has no truth())", "run_robot_loop"
            )
        truth = robot.truth()
        start = StateEstimate(t0, truth.q_rad, truth.v_rad_s, truth.p_kpa)
        u_in_force = truth.command_kpa
    else:
        check_estimate(params, initial_state)
        start = StateEstimate(t0, np.array(initial_state.q_rad, float), np.array(initial_state.v_rad_s, float),
                              np.array(initial_state.p_kpa, float))
        u_in_force = start.p_kpa.copy()
    if estimator is not None:
        estimator.reset(t0, start.q_rad, start.p_kpa)
    controller.reset(start, u_in_force)
    # Timed actions between ticks: (time, kind, value), kind 0 payload event, 1 delayed command.
    actions: list[tuple[float, int, object]] = [(t0 + e.t_s, 0, e.mass_kg) for e in events]
    p_meas = np.full(nb, np.nan)
    bar = _Progress(ticks, progress if progress is not None else duration_s >= 20.0)
    tol = 1e-9 * period  # "on the next tick": within rounding of its time

    for k in range(ticks):
        t = robot.time_s()
        delivered = poll()
        for r in delivered:
            if isinstance(r, PressureReading):
                p_meas = r.p_kpa
        truth = robot.truth() if has_truth else None
        if estimator is None:
            est = StateEstimate(t, truth.q_rad, truth.v_rad_s, truth.p_kpa, False)
        else:
            try:
                est = estimator.update(t, delivered)
            except SensorError as exc:
                exc.add_note(f"raised by the estimator at t = {t:.4f} s of the closed-loop run")
                raise
            check_estimate(params, est)
        goal = goals.at(t - t0)
        started = time.perf_counter()
        step = controller.step(t, est, goal)
        wall = time.perf_counter() - started
        u = check_vector("controller step u_kpa", step.u_kpa, nb)
        if command_delay == "none":
            u_in_force = _send(robot, params, u)
        else:
            t_apply = t + (controller.dt_s if command_delay == "period" else wall)
            queued = [a[0] for a in actions if a[1] == 1]
            if queued:
                t_apply = max(t_apply, queued[-1])  # commands act in the order they were issued
            actions.append((t_apply, 1, u))
            actions.sort(key=lambda a: (a[0], a[1]))

        log["t_s"][k] = t
        if truth is not None:
            log["q_true_rad"][k], log["v_true_rad_s"][k], log["p_true_kpa"][k] = truth.q_rad, truth.v_rad_s, truth.p_kpa
        log["q_est_rad"][k], log["v_est_rad_s"][k], log["p_est_kpa"][k] = est.q_rad, est.v_rad_s, est.p_kpa
        log["degraded"][k], log["goal_rad"][k], log["u_cmd_kpa"][k] = est.degraded, goal, u
        log["p_meas_kpa"][k] = p_meas
        log["solve_time_s"][k], log["iterations"][k], log["fallback_used"][k] = (
            wall,
            step.iterations,
            step.fallback_used,
        )
        status.append(str(step.status))
        infos.append(step.info)

        # Until the next tick: each action at its time, unless that time falls on the next tick
        # (then it acts after the next controller step, as on a fixed step grid).
        t_next = t0 + (k + 1) * period
        while actions and actions[0][0] <= t_next:
            robot.wait_until(actions[0][0])
            if robot.time_s() >= t_next - tol:
                break
            _, kind, value = actions.pop(0)
            if kind == 0:
                robot.set_payload(value)
            else:
                u_in_force = _send(robot, params, value)
        robot.wait_until(t_next)
        log["u_applied_kpa"][k] = u_in_force
        if has_truth:
            end = robot.truth()
            log["payload_kg"][k], log["limit_violations"][k] = end.payload_kg, end.limit_violations
        bar.update(k + 1, robot.time_s() - t0)
    poll()  # what arrived during the last period (logged, not estimated)

    if isinstance(robot, SupportsReadingsLog):
        produced = robot.readings_log()
    else:
        produced = polled
    pr = [r for _, r in produced if isinstance(r, PressureReading)]
    mc = [(d, r) for d, r in produced if isinstance(r, MocapReading)]
    ac = [r for _, r in produced if isinstance(r, AccelReading)]
    frames = tuple(mc[0][1].frames) if mc else ()
    m = len(frames)
    log.update(
        {
            "status": np.array(status, dtype=str),
            **info_arrays(infos),
            "pressure_t_s": np.array([r.t_s for r in pr]),
            "pressure_kpa": np.array([r.p_kpa for r in pr]).reshape(len(pr), nb),
            "mocap_t_s": np.array([r.t_s for _, r in mc]),
            "mocap_delivered_s": np.array([d for d, _ in mc]),
            "mocap_quat_xyzw": np.array([r.quat_xyzw for _, r in mc]).reshape(len(mc), m, 4),
            "mocap_valid": np.array([r.valid for _, r in mc], dtype=bool).reshape(len(mc), m),
            "mocap_frames": np.array(frames, dtype=str),
            "accel_t_s": np.array([r.t_s for r in ac]),
            "accel_m_s2": np.array([r.accel_m_s2 for r in ac]).reshape(len(ac), 2),
            "joint_names": np.array(params.joint_names, dtype=str),
            "actuated_indices": np.array(params.actuated_indices, dtype=np.int64),
            "dt_control_s": np.array(controller.dt_s),
            "dt_plant_s": np.array(float(getattr(robot, "dt_plant_s", math.nan))),
            "duration_s": np.array(duration_s),
            "seed": np.array(int(getattr(robot, "seed", -1))),
            "params_name": np.array(params.name),
            "controller_name": np.array(str(getattr(controller, "name", type(controller).__name__))),
            "estimator_name": np.array("oracle" if estimator is None else type(estimator).__name__),
            "command_delay": np.array(command_delay),
        }
    )
    return RunLog(log)


def _send(robot: Robot, params: ArmParams, u_kpa: np.ndarray) -> np.ndarray:
    """check_command, send; returns the command now in force."""
    u = check_command(params, u_kpa, "controller step u_kpa")
    robot.send_command(u)
    return u


__all__ = [
    "COMMAND_DELAYS",
    "GoalSchedule",
    "NmpcArmError",
    "PayloadEvent",
    "RunConfig",
    "run_closed_loop",
    "run_robot_loop",
]
