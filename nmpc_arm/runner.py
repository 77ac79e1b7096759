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
With a fixed command delay (RunConfig.command_delay_s, run_robot_loop's command_delay_s) every command
acts that much later again (a transport delay of the ideal plant; a whole number of periods lands on a
tick and acts after that tick's controller step, an exact delay of that many periods).
Commands are held between applications. Between ticks the robot waits (wait_until) for each payload
event and delayed command and applies it; the simulator's plant steps at its own rate (a timed action
acts at the first plant step at or after its time; one that falls on the next tick acts after that
tick's controller step) and its sensors sample at their rates. Every command sent has passed
robot.check_command (shape, finite, within [p_min, p_max]).

``estimator=None`` is an ORACLE for tests and debugging: the controller receives the robot's true
q, v, p (never degraded; simulator only, robot.truth()). Real experiments pass an Estimator
(nmpc_arm.estimation).

Safety supervisor (nmpc_arm.safety, on by default, ``supervisor=None`` switches it off): at each tick,
before the controller steps, it judges the estimate (a SensorError from the estimator becomes "no
estimate" instead of ending the run), the measured pressures against their commands and the joint
limits; on a fault the controller is not stepped and the supervisor's command (hold, then vent) is
sent through the same path (delay, check_command). Its mode and reason are logged per tick.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from .actions import ActionQueue, PayloadChange
from .control.base import Controller, check_estimate, check_goal
from .errors import NmpcArmError, ParameterError, SensorError, ShapeError
from .estimation.base import SupportsHealth
from .logbuffer import LogBuffer, run_metadata
from .params import ArmParams
from .plant import PlantConfig
from .robot import CommandCheck, Robot, SimulatedRobot, SupportsPayload, SupportsReadingsLog, SupportsTruth
from .runlog import RunLog
from .safety import Supervisor, SupervisorSettings
from .sensors import SensorConfig
from .signals import ControlStep, PressureReading, StateEstimate

COMMAND_DELAYS = ("none", "period", "solve_time")
DEFAULT_SUPERVISOR = SupervisorSettings()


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
    default_sensor_config(params); progress: stderr progress bar (None: on for runs >= 20 s);
    command_delay_s [s]: a fixed further delay of every command (module docstring; default 0)."""

    duration_s: float
    command_delay: str = "none"
    plant: PlantConfig = field(default_factory=PlantConfig)
    sensors: SensorConfig | None = None
    progress: bool | None = None
    command_delay_s: float = 0.0

    def __post_init__(self) -> None:
        _check_timing(self.duration_s, self.command_delay, "RunConfig", self.command_delay_s)


def _check_timing(duration_s: float, command_delay: str, where: str, command_delay_s: float = 0.0) -> None:
    if not (math.isfinite(duration_s) and duration_s > 0.0):
        raise ParameterError("duration_s", duration_s, "finite and > 0", where)
    if command_delay not in COMMAND_DELAYS:
        raise ParameterError("command_delay", command_delay, f"one of {COMMAND_DELAYS}", where)
    if isinstance(command_delay_s, bool) or not isinstance(command_delay_s, (int, float)) \
            or not (math.isfinite(command_delay_s) and command_delay_s >= 0.0):
        raise ParameterError("command_delay_s", command_delay_s, "finite and >= 0 [s]", where)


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
    supervisor: SupervisorSettings | None = DEFAULT_SUPERVISOR,
) -> RunLog:
    """Run the closed loop on the simulator for config.duration_s and log every signal (nmpc_arm.runlog).

    params: the TRUE arm the plant simulates (the controller may hold other parameters).
    goals: GoalSchedule of the actuated joints. estimator: an Estimator, or None for the oracle
    (true state; see module docstring). x0 (nx,): initial plant state (default at rest, q = 0,
    p = 0). seed: all randomness (sensor noise, dropouts, plant disturbance) derives from it.
    supervisor: the safety supervisor's settings (None: off; see run_robot_loop).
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
        supervisor=supervisor,
        command_delay_s=config.command_delay_s,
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
    supervisor: SupervisorSettings | None = DEFAULT_SUPERVISOR,
    command_delay_s: float = 0.0,
) -> RunLog:
    """Run the closed loop on any Robot (nmpc_arm.robot) for duration_s [s]; log every signal.

    Run time 0 is robot.time_s() at the call (t0): goals and payload_events are relative to it;
    ticks are due at t0 + k·period_s (period_s: default controller.dt_s; the simulator's grid
    multiple from run_closed_loop); the estimator, the controller and the log see the robot's clock.
    estimator: an Estimator, or None for the oracle (the robot's truth(); simulator only).
    command_delay: one of COMMAND_DELAYS; command_delay_s [s] a fixed further delay of every command.
    payload_events: only for a robot with set_payload.
    initial_state: the state the run starts from (at rest; its p_kpa also taken as the command in
    force); None: the robot's truth() (simulator); a robot without truth() needs one.
    Every command passes check_command (shape, finite, within limits) before it is sent.
    supervisor: settings of the safety supervisor (nmpc_arm.safety; default on: it never intervenes in a
    healthy run); a SensorError raised by the estimator is then "no estimate" for the supervisor (hold,
    then vent; the run goes on). None switches it off: a SensorError then propagates with the tick time
    added as a note.
    Any exception (KeyboardInterrupt included) propagates with the log of the ticks that ran attached
    (partial_log(exc); its 'error' entry names the exception, 'ticks_done' counts the ticks).
    Log keys of nmpc_arm.runlog; without truth() the *_true_* columns are NaN, payload_kg is NaN,
    limit_violations 0 (no command outside the limits is ever sent), dt_plant_s NaN, seed -1.
    """
    period, events = _check_run(robot, controller, goals, duration_s, estimator, command_delay, payload_events,
                                period_s)
    _check_timing(duration_s, command_delay, "run_robot_loop", command_delay_s)
    params = robot.params
    ticks = int(math.ceil(duration_s / controller.dt_s - 1e-9))
    buffer = LogBuffer(params, ticks)
    polled: list[tuple[float, object]] = []  # (poll time, reading): the log of a robot without readings_log
    t0 = robot.time_s()
    start, u_in_force = _start(robot, controller, estimator, initial_state, t0)
    guard = None
    if supervisor is not None:
        guard = Supervisor(params, supervisor, controller.dt_s)
        guard.reset(t0, start.p_kpa, u_in_force)
    actions = ActionQueue(tuple(PayloadChange(t0 + e.t_s, e.mass_kg) for e in events))
    bar = _Progress(ticks, progress if progress is not None else duration_s >= 20.0)
    loop = _TickLoop(robot, controller, estimator, goals, command_delay, period, t0, buffer, polled, actions,
                     guard, command_delay_s)
    done = 0
    try:
        for k in range(ticks):
            u_in_force = loop.tick(k, u_in_force)
            done = k + 1
            bar.update(done, robot.time_s() - t0)
        loop.poll()  # what arrived during the last period (logged, not estimated)
    except BaseException as exc:  # KeyboardInterrupt included: the ticks that ran are kept
        try:
            exc.partial_log = _finish(buffer, done, robot, polled, controller, estimator, duration_s,
                                      command_delay, error=f"{type(exc).__name__}: {exc}")
        except Exception as log_exc:  # never mask the error that stopped the run
            exc.add_note(f"the partial log could not be built: {log_exc!r}")
        raise
    return _finish(buffer, ticks, robot, polled, controller, estimator, duration_s, command_delay)


def _finish(buffer: LogBuffer, ticks_done: int, robot, polled, controller, estimator, duration_s: float,
            command_delay: str, error: str = "") -> RunLog:
    produced = robot.readings_log() if isinstance(robot, SupportsReadingsLog) else polled
    meta = run_metadata(robot.params, robot, controller, estimator, duration_s, command_delay)
    meta.update(ticks_done=ticks_done, error=error)
    if isinstance(estimator, SupportsHealth):
        meta.update({f"rejected_{reason}": int(n) for reason, n in estimator.rejections.items()})
    return buffer.finish(ticks_done, produced, meta)


def partial_log(exc: BaseException) -> RunLog | None:
    """The log of the ticks that ran before exc stopped run_robot_loop (its 'error' entry names exc), or
    None when exc did not come out of a run."""
    return getattr(exc, "partial_log", None)


def _check_run(robot, controller, goals: GoalSchedule, duration_s: float, estimator, command_delay: str,
               payload_events: Sequence[PayloadEvent], period_s: float | None) -> tuple[float, list[PayloadEvent]]:
    """Validate a run's arguments; returns (tick period [s], payload events in time order)."""
    _check_timing(duration_s, command_delay, "run_robot_loop")
    if not isinstance(robot, Robot):
        raise ParameterError("robot", type(robot).__name__, "an nmpc_arm.robot.Robot", "run_robot_loop")
    goals.validate(robot.params)
    period = float(controller.dt_s if period_s is None else period_s)
    if not (math.isfinite(period) and period > 0.0):
        raise ParameterError("period_s", period_s, "finite and > 0 [s]", "run_robot_loop")
    if estimator is None and not isinstance(robot, SupportsTruth):
        raise ParameterError("estimator", None, "an Estimator: the oracle needs the robot's truth()", "run_robot_loop")
    events = sorted(payload_events, key=lambda e: e.t_s)
    if events and not isinstance(robot, SupportsPayload):
        raise ParameterError(
            "payload_events",
            tuple(events),
            "none for a robot without set_payload (a real payload is physical: docs/hardware.md)",
            "run_robot_loop",
        )
    return period, events


def _start(robot: Robot, controller: Controller, estimator, initial_state: StateEstimate | None,
           t0: float) -> tuple[StateEstimate, np.ndarray]:
    """Reset the estimator and the controller at the run's start state; returns (that state, the command
    in force)."""
    params = robot.params
    if initial_state is None:
        if not isinstance(robot, SupportsTruth):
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
    return start, u_in_force


class _TickLoop:
    """One controller tick and the wait to the next: readings → estimate → supervisor → step → command (now
    or queued), then the timed actions until the next tick (module docstring: timeline)."""

    def __init__(self, robot: Robot, controller: Controller, estimator, goals: GoalSchedule, command_delay: str,
                 period_s: float, t0: float, buffer: LogBuffer, polled: list, actions: ActionQueue,
                 supervisor: Supervisor | None = None, command_delay_s: float = 0.0) -> None:
        self.robot, self.controller, self.estimator, self.goals = robot, controller, estimator, goals
        self.command_delay_s = float(command_delay_s)
        self.params = robot.params
        self.command_delay, self.period_s, self.t0 = command_delay, period_s, t0
        self.buffer, self.polled, self.actions = buffer, polled, actions
        self.supervisor = supervisor
        self.check = CommandCheck(self.params)   # check_command, its limits computed once
        self.has_truth = isinstance(robot, SupportsTruth)
        self.health = estimator if isinstance(estimator, SupportsHealth) else None   # once: a Protocol check ~10 µs
        self.p_meas = np.full(2 * self.params.n_actuated, np.nan)
        self.tol = 1e-9 * period_s  # "on the next tick": within rounding of its time

    def poll(self) -> list:
        readings = self.robot.poll()
        t_poll = self.robot.time_s()
        self.polled.extend((t_poll, r) for r in readings)
        return readings

    def estimate(self, t: float, delivered: list, truth) -> StateEstimate | None:
        """The estimate at t; None when the estimator raised SensorError and a supervisor takes it."""
        if self.estimator is None:
            return StateEstimate(t, truth.q_rad, truth.v_rad_s, truth.p_kpa, False)
        try:
            est = self.estimator.update(t, delivered)
        except SensorError as exc:
            if self.supervisor is not None:
                return None
            exc.add_note(f"raised by the estimator at t = {t:.4f} s of the closed-loop run")
            raise
        check_estimate(self.params, est)
        return est

    def decide(self, t: float, est: StateEstimate | None, goal: np.ndarray,
               u_in_force: np.ndarray) -> tuple[ControlStep, float, str, str]:
        """(step, its wall time [s], supervisor mode, reason): the controller's step, or the supervisor's
        command when it holds or vents (the controller is then not stepped)."""
        mode, reason = "off", ""
        if self.supervisor is not None:
            health = self.health
            decision = self.supervisor.check(t, est, u_in_force,
                                             data_age_s=None if health is None else health.data_age_s)
            mode, reason = decision.mode, decision.reason
            if decision.u_kpa is not None:
                return (ControlStep(decision.u_kpa, status=f"supervisor {mode}: {reason}", fallback_used=True),
                        0.0, mode, reason)
            if decision.resume:
                self.controller.reset(est, u_in_force)
        started = time.perf_counter()
        step = self.controller.step(t, est, goal)
        return step, time.perf_counter() - started, mode, reason

    def tick(self, k: int, u_in_force: np.ndarray) -> np.ndarray:
        """Run tick k; returns the command in force at the end of its period."""
        robot, nb = self.robot, 2 * self.params.n_actuated
        t = robot.time_s()
        delivered = self.poll()
        for r in delivered:
            if isinstance(r, PressureReading):
                self.p_meas = r.p_kpa
        # the truth is for the oracle and the log: with an estimator it is read after the send (the
        # simulators' truth() is the same until the next plant step or the next receive)
        truth = robot.truth() if self.has_truth and self.estimator is None else None
        est = self.estimate(t, delivered, truth)
        goal = self.goals.at(t - self.t0)
        step, wall, mode, reason = self.decide(t, est, goal, u_in_force)
        u = self.check(step.u_kpa, "controller step u_kpa")     # check_command: shape, finite, limits
        if self.command_delay == "none" and self.command_delay_s == 0.0:
            robot.send_command(u)      # first: the supervisor's and the log's bookkeeping can wait
            u_in_force = u
            if self.supervisor is not None:
                self.supervisor.commanded(u)
        else:
            if self.supervisor is not None:
                self.supervisor.commanded(u)
            base = {"none": 0.0, "period": self.controller.dt_s, "solve_time": wall}[self.command_delay]
            self.actions.push_command(t + base + self.command_delay_s, u)
        if truth is None and self.has_truth:
            truth = robot.truth()
        if est is None:  # no estimate (SensorError): logged as NaN, degraded
            n = self.params.n_joints
            est = StateEstimate(t, np.full(n, np.nan), np.full(n, np.nan), np.full(nb, np.nan), True)
        self.buffer.record_tick(k, t, truth, est, goal, u, self.p_meas, wall, step)
        self.buffer.record_supervisor(k, mode, reason)
        u_in_force = self.wait_for_next_tick(k, u_in_force)
        self.buffer.record_period_end(k, u_in_force, robot.truth() if self.has_truth else None)
        return u_in_force

    def wait_for_next_tick(self, k: int, u_in_force: np.ndarray) -> np.ndarray:
        """Each timed action at its time, unless that time falls on the next tick (then it acts after
        the next controller step, as on a fixed step grid); returns the command in force."""
        robot, actions = self.robot, self.actions
        t_next = self.t0 + (k + 1) * self.period_s
        while actions and actions.next_time_s() <= t_next:
            robot.wait_until(actions.next_time_s())
            if robot.time_s() >= t_next - self.tol:
                break
            action = actions.pop()
            if isinstance(action, PayloadChange):
                robot.set_payload(action.mass_kg)
            else:
                u_in_force = _send(robot, self.check, action.u_kpa)
        robot.wait_until(t_next)
        return u_in_force


def _send(robot: Robot, check: CommandCheck, u_kpa: np.ndarray) -> np.ndarray:
    """check_command, send; returns the command now in force."""
    u = check(u_kpa, "controller step u_kpa")
    robot.send_command(u)
    return u


__all__ = [
    "COMMAND_DELAYS",
    "DEFAULT_SUPERVISOR",
    "GoalSchedule",
    "NmpcArmError",
    "PayloadEvent",
    "RunConfig",
    "run_closed_loop",
    "partial_log",
    "run_robot_loop",
]
