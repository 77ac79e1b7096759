"""The one multi-rate closed loop every experiment runs: plant → sensors → estimator → controller.

Timeline (controller period T_c = controller.dt_s, an integer multiple of the plant step):
at each tick t_k = k·T_c the estimator gets every reading delivered by t_k (a reading taken at t is
delivered at t + its sensor's latency), the controller steps on the estimate and the goal in force,
and its command is applied
  - 'none':       at t_k (no delay),
  - 'period':     at t_k + T_c (one control period late, as a controller that publishes its
                  result at the next tick),
  - 'solve_time': at t_k + the measured wall time of the step (as on hardware; this makes the run
                  depend on the machine's speed, so it is not bit-for-bit repeatable).
Commands are held between applications. Between ticks the plant steps at its own rate, payload events
act at the first plant step at or after their time, and the sensors sample at their rates.

``estimator=None`` is an ORACLE for tests and debugging: the controller receives the plant's true
q, v, p (never degraded). Real experiments pass an Estimator (nmpc_arm.estimation).
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from .control.base import Controller, check_estimate, check_goal
from .errors import NmpcArmError, ParameterError, SensorError, ShapeError
from .params import ArmParams
from .plant import Plant, PlantConfig, check_vector
from .runlog import RunLog
from .sensors import SensorConfig, Sensors, default_sensor_config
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
        if not (math.isfinite(self.duration_s) and self.duration_s > 0.0):
            raise ParameterError("duration_s", self.duration_s, "finite and > 0", "RunConfig")
        if self.command_delay not in COMMAND_DELAYS:
            raise ParameterError("command_delay", self.command_delay, f"one of {COMMAND_DELAYS}", "RunConfig")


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
) -> RunLog:
    """Run the closed loop for config.duration_s and log every signal (see nmpc_arm.runlog).

    params: the TRUE arm the plant simulates (the controller may hold other parameters).
    goals: GoalSchedule of the actuated joints. estimator: an Estimator, or None for the oracle
    (true state; see module docstring). x0 (nx,): initial plant state (default at rest, q = 0,
    p = 0). seed: all randomness (sensor noise, dropouts, plant disturbance) derives from it.
    A SensorError raised by the estimator propagates with the tick time added as a note.
    """
    goals.validate(params)
    n, na, nb = params.n_joints, params.n_actuated, 2 * params.n_actuated
    seq_plant, seq_sensors = np.random.SeedSequence(seed).spawn(2)
    plant = Plant(params, config.plant, x0=x0, seed=seq_plant)
    dt = plant.config.dt_s
    per_tick = controller.dt_s / dt
    if not (per_tick >= 1.0 - 1e-9 and abs(per_tick - round(per_tick)) < 1e-6):
        raise ParameterError(
            "controller.dt_s",
            controller.dt_s,
            f"an integer multiple of the plant step {dt:.6g} s",
            "run_closed_loop",
        )
    per_tick = int(round(per_tick))
    ticks = int(math.ceil(config.duration_s / controller.dt_s - 1e-9))
    sensors = Sensors(params, config.sensors or default_sensor_config(params), dt, seed=seq_sensors)
    events = sorted(payload_events, key=lambda e: e.t_s)

    log = {
        "t_s": np.zeros(ticks),
        "q_true_rad": np.zeros((ticks, n)),
        "v_true_rad_s": np.zeros((ticks, n)),
        "p_true_kpa": np.zeros((ticks, nb)),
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
        "payload_kg": np.zeros(ticks),
        "limit_violations": np.zeros(ticks, dtype=np.int64),
    }
    status: list[str] = []
    streams: dict[str, list] = {"pressure": [], "mocap": [], "accel": []}
    inbox: list[tuple[float, int, object]] = []  # (delivery time, order, reading)
    order = 0

    def collect() -> None:
        nonlocal order
        for t_del, reading in sensors.sample(plant):
            inbox.append((t_del, order, reading))
            order += 1
            if isinstance(reading, PressureReading):
                streams["pressure"].append(reading)
            elif isinstance(reading, MocapReading):
                streams["mocap"].append((t_del, reading))
            elif isinstance(reading, AccelReading):
                streams["accel"].append(reading)

    q0, p0 = plant.q, plant.p
    if estimator is not None:
        estimator.reset(0.0, q0, p0)
    controller.reset(StateEstimate(0.0, q0, plant.v, p0), plant.command_kpa)
    collect()
    pending: list[tuple[float, np.ndarray]] = []  # (apply time, command), in order of issue
    p_meas = np.full(nb, np.nan)
    event_i = 0
    progress = _Progress(ticks, config.progress if config.progress is not None else config.duration_s >= 20.0)
    eps = 1e-9 * dt

    for k in range(ticks):
        t = plant.t_s
        inbox.sort(key=lambda r: (r[0], r[1]))
        n_due = 0
        while n_due < len(inbox) and inbox[n_due][0] <= t + eps:
            n_due += 1
        delivered = [r[2] for r in inbox[:n_due]]
        del inbox[:n_due]
        for r in delivered:
            if isinstance(r, PressureReading):
                p_meas = r.p_kpa
        if estimator is None:
            est = StateEstimate(t, plant.q, plant.v, plant.p, False)
        else:
            try:
                est = estimator.update(t, delivered)
            except SensorError as exc:
                exc.add_note(f"raised by the estimator at t = {t:.4f} s of the closed-loop run")
                raise
            check_estimate(params, est)
        goal = goals.at(t)
        start = time.perf_counter()
        step = controller.step(t, est, goal)
        wall = time.perf_counter() - start
        u = check_vector("controller step u_kpa", step.u_kpa, nb)
        if config.command_delay == "none":
            plant.set_command(u)
        else:
            t_apply = t + (controller.dt_s if config.command_delay == "period" else wall)
            if pending:
                t_apply = max(t_apply, pending[-1][0])
            pending.append((t_apply, u))

        log["t_s"][k] = t
        log["q_true_rad"][k], log["v_true_rad_s"][k], log["p_true_kpa"][k] = plant.q, plant.v, plant.p
        log["q_est_rad"][k], log["v_est_rad_s"][k], log["p_est_kpa"][k] = est.q_rad, est.v_rad_s, est.p_kpa
        log["degraded"][k], log["goal_rad"][k], log["u_cmd_kpa"][k] = est.degraded, goal, u
        log["p_meas_kpa"][k] = p_meas
        log["solve_time_s"][k], log["iterations"][k], log["fallback_used"][k] = (
            wall,
            step.iterations,
            step.fallback_used,
        )
        status.append(str(step.status))

        for _ in range(per_tick):
            ts = plant.t_s
            while event_i < len(events) and events[event_i].t_s <= ts + eps:
                plant.set_payload(events[event_i].mass_kg)
                event_i += 1
            while pending and pending[0][0] <= ts + eps:
                plant.set_command(pending.pop(0)[1])
            plant.step()
            collect()
        log["u_applied_kpa"][k] = plant.command_kpa
        log["payload_kg"][k] = plant.payload_kg
        log["limit_violations"][k] = plant.limit_violations
        progress.update(k + 1, plant.t_s)

    m = len(sensors.mocap_frames)
    pr, mc, ac = streams["pressure"], streams["mocap"], streams["accel"]
    log.update(
        {
            "status": np.array(status, dtype=str),
            "pressure_t_s": np.array([r.t_s for r in pr]),
            "pressure_kpa": np.array([r.p_kpa for r in pr]).reshape(len(pr), nb),
            "mocap_t_s": np.array([r.t_s for _, r in mc]),
            "mocap_delivered_s": np.array([d for d, _ in mc]),
            "mocap_quat_xyzw": np.array([r.quat_xyzw for _, r in mc]).reshape(len(mc), m, 4),
            "mocap_valid": np.array([r.valid for _, r in mc], dtype=bool).reshape(len(mc), m),
            "mocap_frames": np.array(sensors.mocap_frames, dtype=str),
            "accel_t_s": np.array([r.t_s for r in ac]),
            "accel_m_s2": np.array([r.accel_m_s2 for r in ac]).reshape(len(ac), 2),
            "joint_names": np.array(params.joint_names, dtype=str),
            "actuated_indices": np.array(params.actuated_indices, dtype=np.int64),
            "dt_control_s": np.array(controller.dt_s),
            "dt_plant_s": np.array(dt),
            "duration_s": np.array(config.duration_s),
            "seed": np.array(seed),
            "params_name": np.array(params.name),
            "controller_name": np.array(str(getattr(controller, "name", type(controller).__name__))),
            "estimator_name": np.array("oracle" if estimator is None else type(estimator).__name__),
            "command_delay": np.array(config.command_delay),
        }
    )
    return RunLog(log)


__all__ = ["COMMAND_DELAYS", "GoalSchedule", "NmpcArmError", "PayloadEvent", "RunConfig", "run_closed_loop"]
