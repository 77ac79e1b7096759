"""`nmpc-arm realtime`: one controller against a robot in another process on the wall clock, next to the
same experiment in simulated time.

Experiment: the arm starts where the robot is (at rest after robot-sim starts); the goals cycle through
setup.ARM_POSES_DEG, each held segment_s, for duration_s; the real estimator (or, with oracle, the
robot's TRUTH). The controller ticks at rate_hz on the robot clock, phase_s after the robot's 1/rate_hz
grid (where its sensors sample), so it sees the same readings at each tick as the simulated-time run. A
two-phase controller (RTI) prepares after each command is sent (control.phases.split_phases).

The wall-clock loop (docs/hardware.md: "Holding the period"): the MocapEstimator's compiled fit
(mocap_fit, estimation.mocap_fit; the simulated-time run uses the same), readings fused while the loop
waits for the next tick (early_fusion: estimation.early.EarlyFusion on ZmqRobot.while_waiting, after the
command and the preparation), no garbage collection during the run (gc.freeze, gc.disable), robot-sim
and the controller pinned to two different cores (pin, when there are two), timer slack 1 µs and a busy
spin for the last 0.1 ms of each wait (ZmqRobot.wait_until).

Timing figures of the wall-clock run (ZmqRobot's records):
  deadline misses: ticks whose work (poll, estimator, feedback, send, preparation, logging) ended after
    the next tick was due (wait_until entered late), and their share of the ticks;
  wake-up jitter: how late each tick started against its due time (p50 / p99 / max);
  end-to-end latency: the newest reading leaving the robot → the robot taking the command (and its
    client part: → the command sent; and → the simulated plant's next 1/1200 s step, which applies it);
  tick work (a wake-up to the next wait), feedback (the runner's step time), preparation;
  late / stale readings, dropped messages, unanswered commands (Accounting), the robot's late plant steps;
  CPU time (what the machine's load does not change): the controller process's per tick, the main
  thread's per tick phase (ZmqRobot.cpu_marks: poll → command, the send and the preparation, logging,
  waiting — early fusion included, which is also timed alone), and robot-sim's share of a core.
Control figures of both runs, from the true joint angles: rms_error_deg, final_error_deg (mean |q − goal|
over the last 20 % of each goal segment), settling_time_s (mean 2 % settling time of the steps > 2°).
"""

from __future__ import annotations

import gc
import math
import os
from dataclasses import asdict, dataclass

import numpy as np

from ..console import progress, stdout_to_stderr
from ..errors import ParameterError, SensorError, WireError
from ..estimation import default_estimator as make_estimator
from ..models import ControllerModels, controller_params, estimator_params
from ..params import ArmParams
from ..runlog import RunLog
from ..runner import GoalSchedule, RunConfig, run_closed_loop, run_robot_loop
from ..sensors import default_sensor_config
from .setup import ARM_POSES_DEG, solve_time_stats, step_figures

PLANT_DT_S = 1.0 / 1200.0


@dataclass(frozen=True)
class RealtimeConfig:
    """controller: name; rate_hz [Hz]; duration_s [s]; segment_s [s]: each goal held this long;
    phase_s [s]: ticks this long after the robot's 1/rate grid; oracle: the robot's TRUTH instead of the
    real estimator; simulated: also run the experiment in simulated time; seed: the robot's and the
    simulated run's seed; mocap_fit: the MocapEstimator's fit (estimation.mocap.FIT_METHODS), in both
    runs; early_fusion: fuse readings while waiting for the tick; pin: robot-sim and the controller on
    two different cores (when this process may use two); rt_priority: robot-sim and the controller loop
    SCHED_FIFO at this priority during the run, their ZeroMQ I/O threads one above (None: the normal
    policy; needs root)."""

    controller: str = "nmpc-rti"
    rate_hz: float = 300.0
    duration_s: float = 20.0
    segment_s: float = 5.0
    phase_s: float = 1.5e-4
    oracle: bool = False
    simulated: bool = True
    seed: int = 0
    mocap_fit: str = "compiled"
    early_fusion: bool = True
    pin: bool = True
    rt_priority: int | None = None

    def __post_init__(self) -> None:
        for name in ("rate_hz", "duration_s", "segment_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ParameterError(name, v, "finite and > 0", "RealtimeConfig")
        if not (math.isfinite(self.phase_s) and 0.0 <= self.phase_s < 1.0 / self.rate_hz):
            raise ParameterError("phase_s", self.phase_s, f"in [0, 1/rate_hz = {1.0 / self.rate_hz:.6g}) s",
                                 "RealtimeConfig")
        from ..estimation.mocap import FIT_METHODS

        if self.mocap_fit not in FIT_METHODS:
            raise ParameterError("mocap_fit", self.mocap_fit, f"one of {FIT_METHODS}", "RealtimeConfig")
        if self.rt_priority is not None and not (isinstance(self.rt_priority, int) and 1 <= self.rt_priority <= 99):
            raise ParameterError("rt_priority", self.rt_priority, "an integer 1..99 or None", "RealtimeConfig")


def build_controller(name: str, model_params: ArmParams | ControllerModels, dt_s: float):
    """The one place this experiment builds a controller (repoint here when the factory moves); an
    ArmParams or each controller's own model form (models.ControllerModels)."""
    from dataclasses import replace

    from ..control.registry import make_controller
    from ..control.settings import MpcSettings

    return make_controller(name, controller_params(model_params, name), settings=replace(MpcSettings(), dt_s=dt_s))


def _estimator(true_params: ArmParams, model_params: ArmParams | ControllerModels, mocap_fit: str):
    """The plant's sensors' estimator, built from the identified model (never the plant's truth)."""
    return make_estimator(estimator_params(model_params), default_sensor_config(true_params), mocap_fit=mocap_fit)


def goal_schedule(config: RealtimeConfig) -> GoalSchedule:
    """Goals cycling through ARM_POSES_DEG, one per segment_s, over duration_s."""
    poses = list(ARM_POSES_DEG.values())
    n = max(1, int(math.ceil(config.duration_s / config.segment_s - 1e-9)))
    return GoalSchedule(tuple(i * config.segment_s for i in range(n)),
                        tuple(tuple(np.radians(poses[i % len(poses)])) for i in range(n)))


def control_figures(log: RunLog) -> dict:
    """rms_error_deg, final_error_deg, settling_time_s (mean over the settled steps), unsettled_steps,
    fallback_steps of a run, from its true angles and goals; segments where the goal changes (no step
    figures for a segment of fewer than 2 ticks)."""
    act = np.asarray(log["actuated_indices"], dtype=int)
    t, goal = np.asarray(log["t_s"]), np.asarray(log["goal_rad"])
    q = np.asarray(log["q_true_rad"])[:, act]
    err = q - goal
    starts = [0, *np.flatnonzero(np.any(np.diff(goal, axis=0) != 0.0, axis=1)) + 1]
    bounds = list(zip(starts, [*starts[1:], len(t)], strict=True))
    final, settle, unsettled = [], [], 0
    for a, b in bounds:
        tail = slice(a + int(0.8 * (b - a)), b)
        final.append(np.mean(np.abs(err[tail])))
        if b - a < 2:     # a late run's first tick can fall past the first goal change
            continue
        for j in range(len(act)):
            y0, y1 = q[a, j], goal[a, j]
            if abs(y1 - y0) < math.radians(2.0):
                continue
            s = step_figures(t[a:b], q[a:b, j], y0, y1)["settling_time_s"]
            if math.isfinite(s):
                settle.append(s)
            else:
                unsettled += 1
    return {"rms_error_deg": math.degrees(float(np.sqrt(np.mean(err ** 2)))),
            "final_error_deg": math.degrees(float(np.mean(final))),
            "settling_time_s": float(np.mean(settle)) if settle else math.nan, "unsettled_steps": unsettled,
            "fallback_steps": int(np.sum(log["fallback_used"])), "ticks": len(t)}


def _align(robot, period_s: float, phase_s: float) -> None:
    """Wait until phase_s after a multiple of period_s on the robot clock (at least 20 ms from now)."""
    t = robot.time_s() + 0.02
    robot.wait_until(math.ceil(t / period_s) * period_s + phase_s)


def cpu_phases(marks: list[tuple[int, float]]) -> dict:
    """Per tick CPU time [s] of the thread that ran the loop, by phase, from ZmqRobot.cpu_marks: for each
    poll, the first send, end of preparation and wait after it, and the next poll. Returns
    solve_time_stats of 'to_command' (poll → send: readings, estimator, supervisor, controller feedback),
    'send_prepare' (the send and the preparation), 'logging' (→ the wait), 'waiting' (the wait until the
    next poll: draining, early fusion, the spin), 'tick' (poll → next poll)."""
    from ..wire.client import CPU_POLL, CPU_PREPARED, CPU_SEND, CPU_WAIT

    rows, current = [], None
    for code, t in marks:
        if code == CPU_POLL:
            if current is not None and None not in current:
                rows.append((*current, t))
            current = [t, None, None, None]
        elif current is not None:
            i = {CPU_SEND: 1, CPU_PREPARED: 2, CPU_WAIT: 3}[code]
            if current[i] is None and all(v is not None for v in current[:i]):
                current[i] = t
    a = np.asarray(rows, dtype=float).reshape(-1, 5)
    d = np.diff(a, axis=1)
    return {name: solve_time_stats(d[:, i]) for i, name in enumerate(("to_command", "send_prepare", "logging",
                                                                          "waiting"))} | {
        "tick": solve_time_stats(a[:, 4] - a[:, 0])}


def timing_figures(robot, first_wait: int, misses_before: int, feedback_s: np.ndarray, first_mark: int = 0,
                   process_cpu_s: float = math.nan, absorb_cpu_s: np.ndarray | None = None) -> dict:
    """The wall-clock run's timing (module docstring) from ZmqRobot's records since wait first_wait and
    cpu mark first_mark; feedback_s: the runner's step times (ticks = commands sent); process_cpu_s: the
    controller process's CPU time over the run [s]; absorb_cpu_s: CPU time of each early-fusion call [s]."""
    waits = np.asarray(robot.waits[first_wait:], dtype=float).reshape(-1, 3)   # target, entered, returned
    ticks = robot.counters.commands_sent
    misses = robot.counters.missed_deadlines - misses_before
    on_time = waits[:, 1] <= waits[:, 0]
    work = waits[1:, 1] - waits[:-1, 2]
    cpu = cpu_phases(robot.cpu_marks[first_mark:])
    cpu["process_per_tick_ms"] = 1e3 * process_cpu_s / max(ticks, 1)
    cpu["early_fusion"] = solve_time_stats(np.asarray([] if absorb_cpu_s is None else absorb_cpu_s))
    return {"ticks": ticks, "deadline_misses": misses, "deadline_miss_pct": 100.0 * misses / max(ticks, 1),
            "wakeup_lateness": solve_time_stats(waits[on_time, 2] - waits[on_time, 0]),
            "latency": solve_time_stats(robot.latencies_s()),
            "latency_to_send": solve_time_stats(robot.send_latencies_s()),
            "latency_to_plant_step": solve_time_stats(robot.plant_latencies_s()),
            "tick_work": solve_time_stats(work),
            "feedback": solve_time_stats(feedback_s),
            "preparation": solve_time_stats(np.asarray(robot.after_send_s)),
            "cpu": cpu,
            "late_readings": robot.counters.late_readings, "stale_readings": robot.counters.stale_readings,
            "shed_readings": robot.counters.shed_readings}


def run_wall_clock(robot, controller, goals: GoalSchedule, config: RealtimeConfig,
                   estimator) -> tuple[RunLog | None, dict]:
    """run_robot_loop on a ZmqSimRobot in real time; returns (log, {"timing", "accounting", "x0", "aborted"}):
    a run stopped by the estimator (SensorError: no valid readings for too long) or by the robot's watchdog
    (WireError: it vented after vent_after_s without a command) has log None, aborted = the error text,
    and the timing until then."""
    import time

    from ..control.phases import split_phases
    from ..estimation.early import EarlyFusion

    if not callable(getattr(robot, "truth", None)):
        raise ParameterError("robot", type(robot).__name__, "a robot that publishes TRUTH (robot-sim): the "
                             "control figures need the true angles", "realtime")
    if robot.status.get("state") == "SAFE":
        robot.rearm()
    ctrl, prepare = split_phases(controller)
    robot.after_send = prepare
    period = 1.0 / config.rate_hz
    _align(robot, period, config.phase_s)
    status0 = dict(robot.status)
    absorb_cpu: list[float] = []
    if estimator is not None and config.early_fusion:
        estimator = EarlyFusion(estimator)

        def absorb(t_s, readings, fuse=estimator.absorb, clock=time.thread_time, out=absorb_cpu):
            c0 = clock()
            fuse(t_s, readings)
            out.append(clock() - c0)

        robot.while_waiting = absorb
    first_wait, misses_before, first_mark = len(robot.waits), robot.counters.missed_deadlines, len(robot.cpu_marks)
    truth = robot.truth()
    x0 = np.concatenate([truth.q_rad, truth.v_rad_s, truth.p_kpa])
    gc.collect()
    gc.freeze()
    gc.disable()       # no collector pauses during the run
    log, aborted = None, None
    cpu0, wall0 = time.process_time(), time.monotonic()
    try:
        log = run_robot_loop(robot, ctrl, goals, config.duration_s, estimator=estimator)
    except (SensorError, WireError) as exc:   # the estimator starved, or the robot vented (its watchdog)
        st = robot.status or {}
        aborted = (f"{exc} after {robot.counters.commands_sent} ticks; the robot process was up to "
                   f"{1e3 * st.get('max_lag_s', math.nan):.1f} ms behind the wall clock ({st.get('late_steps')} late "
                   f"plant steps), {robot.counters.stale_readings} readings arrived stale")
    finally:
        cpu_s, wall_s = time.process_time() - cpu0, time.monotonic() - wall0
        gc.enable()
        gc.unfreeze()
        robot.after_send = robot.while_waiting = None
    accounting = robot.sync()
    feedback = log["solve_time_s"] if log is not None else np.array([])
    timing = timing_figures(robot, first_wait, misses_before, feedback, first_mark, cpu_s, np.asarray(absorb_cpu))
    timing["cpu"]["robot_core_share"] = _core_share(status0, robot.status)
    timing["cpu"]["process_core_share"] = cpu_s / wall_s if wall_s > 0.0 else math.nan
    return log, {"timing": timing, "accounting": {**asdict(accounting), "complete": accounting.complete},
                 "x0": x0, "aborted": aborted}


def _core_share(before: dict, after: dict) -> float:
    """The robot process's CPU time per wall-clock second between two of its STATUS documents (NaN for a
    robot that does not report cpu_s)."""
    try:
        return (after["cpu_s"] - before["cpu_s"]) / (after["wall_s"] - before["wall_s"])
    except (KeyError, TypeError, ZeroDivisionError):
        return math.nan


def run_simulated(true_params: ArmParams, controller, goals: GoalSchedule, config: RealtimeConfig, estimator,
                  x0: np.ndarray) -> RunLog:
    """The same experiment in simulated time from the state x0 the wall-clock run started from."""
    from ..plant import robot_plant_config

    with stdout_to_stderr():
        return run_closed_loop(true_params, controller, goals,
                               RunConfig(config.duration_s, plant=robot_plant_config(true_params), progress=False),
                               estimator=estimator, x0=x0, seed=config.seed)


def relative_differences(wall: dict, sim: dict) -> dict:
    """(wall − sim) / |sim| of rms_error_deg, final_error_deg, settling_time_s."""
    out = {}
    for key in ("rms_error_deg", "final_error_deg", "settling_time_s"):
        a, b = wall.get(key, math.nan), sim.get(key, math.nan)
        out[key] = (a - b) / abs(b) if math.isfinite(a) and math.isfinite(b) and b != 0.0 else math.nan
    return out


def run_realtime(config: RealtimeConfig, true_params: ArmParams, model_params: ArmParams | ControllerModels,
                 params_spec: str, address: str | None = None, profile_dir: str | None = None) -> dict:
    """One run: against the robot at address, or a robot-sim started for it (params_spec, the plant
    profile of true_params, config.seed, the controller period as the driver's slew period). Payload
    {"config", "load_before", "load_after", "timing", "accounting", "wall_clock", "simulated",
    "relative_difference", "robot", "aborted", "cores"} (wall_clock None when aborted; cores: (robot,
    controller) or None when not pinned). profile_dir: CPU-time profiles (cProfile, thread CPU time) of
    the controller loop and of robot-sim, written there as <controller>_<rate>_{client,robot}.prof."""
    from ..actuator.profile import profile_of
    from ..wire.client import connect
    from ..wire.pacing import core_plan, pin_to, restore, set_fifo_priority, set_timer_slack
    from ..wire.process import robot_sim

    dt = 1.0 / config.rate_hz
    per_tick = dt / PLANT_DT_S
    simulated = config.simulated and abs(per_tick - round(per_tick)) < 1e-6 and per_tick >= 1.0 - 1e-9
    progress(f"realtime: building {config.controller} at {config.rate_hz:g} Hz")
    wall_ctrl = build_controller(config.controller, model_params, dt)
    sim_ctrl = build_controller(config.controller, model_params, dt) if simulated else None
    goals = goal_schedule(config)
    load_before = os.getloadavg()

    cores = core_plan() if config.pin else None
    stem = None if profile_dir is None else os.path.join(profile_dir, f"{config.controller}_{config.rate_hz:g}")
    set_timer_slack()

    def session(addr: str) -> tuple[RunLog, dict, dict]:
        pinned = pin_to(cores[1]) if cores is not None else None    # before the client's ZeroMQ context
        if config.rt_priority is not None and not set_fifo_priority(config.rt_priority):
            restore(pinned)
            raise ParameterError("rt_priority", config.rt_priority, "a priority this process may take (root)",
                                 "realtime")
        try:
            io = None if config.rt_priority is None else min(config.rt_priority + 1, 99)
            robot = connect(true_params, addr, io_thread_priority=io)
        except BaseException:
            set_fifo_priority(None)
            restore(pinned)
            raise
        try:
            progress(f"realtime: {config.duration_s:g} s on the wall clock against {addr}"
                     + (f" (robot on core {cores[0]}, controller on core {cores[1]})" if cores else ""))
            estimator = None if config.oracle else _estimator(true_params, model_params, config.mocap_fit)
            log, extra = _profiled(run_wall_clock, None if stem is None else stem + "_client.prof",
                                   robot, wall_ctrl, goals, config, estimator)
            robot_status = {k: robot.status.get(k) for k in ("late_steps", "max_lag_s", "commands_received",
                                                              "commands_accepted", "commands_refused", "state")}
            robot_status["events"] = [e.kind + (f" ({e.detail})" if e.kind == "robot:overrun" else "")
                                      for e in robot.events if e.kind.startswith("robot:")][-20:]
        finally:
            robot.close(vent=True)
            set_fifo_priority(None)     # the simulated-time run and everything after: the normal policy
            restore(pinned)
        return log, extra, robot_status

    if address is None:
        args = ["--params", params_spec, "--seed", str(config.seed), "--plant", profile_of(true_params),
                "--command-period", repr(dt)]
        args += [] if cores is None else ["--cpu", str(cores[0])]
        args += [] if config.rt_priority is None else ["--rt-priority", str(config.rt_priority)]
        args += [] if stem is None else ["--profile", stem + "_robot.prof"]
        with robot_sim(args) as rp:
            log, extra, robot_status = session(rp.address)
    else:
        log, extra, robot_status = session(address)
    load_after = os.getloadavg()
    payload = {"config": asdict(config), "load_before": list(load_before), "load_after": list(load_after),
               "timing": extra["timing"], "accounting": extra["accounting"], "aborted": extra["aborted"],
               "wall_clock": control_figures(log) if log is not None else None,
               "robot": robot_status, "simulated": None, "relative_difference": None,
               "cores": list(cores) if cores is not None else None}
    if extra["aborted"]:
        progress(f"realtime: run aborted: {extra['aborted']}")
    if simulated:
        progress(f"realtime: the same {config.duration_s:g} s in simulated time")
        sim_log = run_simulated(true_params, sim_ctrl, goals, config,
                                None if config.oracle else _estimator(true_params, model_params, config.mocap_fit),
                                extra["x0"])
        payload["simulated"] = control_figures(sim_log)
        if payload["wall_clock"] is not None:
            payload["relative_difference"] = relative_differences(payload["wall_clock"], payload["simulated"])
    return payload


def _profiled(fun, path: str | None, *args):
    """fun(*args), under cProfile with the thread's CPU time as its clock when path (then dumped there)."""
    if path is None:
        return fun(*args)
    import cProfile
    import time

    prof = cProfile.Profile(time.thread_time)
    try:
        return prof.runcall(fun, *args)
    finally:
        prof.dump_stats(path)


def highest_rates(runs: list[dict], max_miss_pct: float = 0.1) -> dict[str, float | None]:
    """Per controller: the highest rate [Hz] among runs that completed with at most max_miss_pct % deadline
    misses, and held every lower rate that was run (None: it held none)."""
    out: dict[str, float | None] = {}
    for name in dict.fromkeys(r["config"]["controller"] for r in runs):
        held = None
        mine = sorted((r for r in runs if r["config"]["controller"] == name), key=lambda r: r["config"]["rate_hz"])
        for r in mine:
            if r["aborted"] or r["timing"]["deadline_miss_pct"] > max_miss_pct:
                break
            held = r["config"]["rate_hz"]
        out[name] = held
    return out


__all__ = ["RealtimeConfig", "build_controller", "control_figures", "cpu_phases", "goal_schedule", "highest_rates",
           "relative_differences", "run_realtime", "run_simulated", "run_wall_clock", "timing_figures"]
