"""The simulated robot in its own process, paced by the wall clock, speaking the wire schema over ZeroMQ.

``RobotServer`` runs a SimulatedRobot (Plant + Sensors) in real time: plant step k (1/1200 s by
default) is computed when the wall clock reaches its start t_k, with the set-point in force then;
readings are published when the wall clock reaches their delivery time (their sampling time + their
sensor's latency, on the plant grid, as SimulatedRobot.poll delivers them). One iteration at wall time t_k:
  1. publish the readings (and the TRUTH) delivered by t_k;
  2. drain the command socket: COMMAND → DriverSafety (limits, slew; ACK or REFUSED), ESTOP, VENT, RESET,
     STATUS_REQUEST (STATUS at once);
  3. the watchdog (DriverSafety.update, on the wall clock); the set-point in force goes to the plant;
  4. one plant step to t_{k+1}, the sensors sample; wait until t_{k+1}, handling each command the moment
     it arrives (ACK at once; its set-point is in force from step k+1: the plant's zero-order hold).
The robot clock is time.monotonic() − epoch (epoch: monotonic at plant time 0, in STATUS; the server takes
one plant step before it starts the clock, to load the compiled step), so a client on the same host reads
the same clock. The driver-side safety runs on that wall clock, as a real driver's would: commands are
fresh by when they arrive (drained as they arrive), whatever the plant's time. When the process falls
behind the wall clock it steps without sleeping until it catches up (plant time then runs faster than the
wall clock: a watchdog on plant time would trip on a controller that sent at its rate all along), and
counts those steps as late (STATUS 'late_steps', 'max_lag_s', an 'overrun' event at most once a second).

Sockets (endpoints): readings, TRUTH, ACK/REFUSED, EVENT and STATUS on a PUB socket bound at `bind`;
commands on a PULL socket bound at the next port (or a free one when bind's port is 0), announced in
STATUS as commands_port.
"""

from __future__ import annotations

import gc
import json
import math
import os
import re
import select
import socket
import threading
import time
from dataclasses import dataclass, field

import numpy as np
import zmq

from ..errors import ParameterError, WireError
from ..params import ArmParams
from ..plant import PlantConfig
from ..robot import SimulatedRobot, bladder_names
from ..sensors import SensorConfig
from . import messages as m
from .pacing import fifo_io_threads
from .safety import DriverSafety, SafetyConfig

DEFAULT_BIND = "tcp://127.0.0.1:5560"
_ENDPOINT = re.compile(r"^tcp://([^:/]+):(\d+|\*)$")


def endpoints(bind: str) -> tuple[str, str]:
    """(readings, commands) bind addresses of a 'tcp://HOST:PORT' bind address: PORT and PORT + 1, or two
    free ports for PORT 0 (or '*')."""
    match = _ENDPOINT.match(bind)
    if not match:
        raise ParameterError("bind", bind, "tcp://HOST:PORT (PORT 0 or * for free ports)", "robot-sim")
    host, port = match.groups()
    if port in ("0", "*"):
        return f"tcp://{host}:*", f"tcp://{host}:*"
    p = int(port)
    if not 0 < p < 65535:
        raise ParameterError("bind port", p, "1..65534 (the commands take the next port)", "robot-sim")
    return f"tcp://{host}:{p}", f"tcp://{host}:{p + 1}"


@dataclass(frozen=True)
class ServerConfig:
    """bind: readings address (commands on the next port); status_period_s [s]: STATUS interval;
    duration_s [s]: stop after this much plant time (None: until stop is set); safety: SafetyConfig;
    plant: PlantConfig; sensors: SensorConfig (None: default_sensor_config); seed: all randomness;
    events_path: JSON-lines file of every event (None: none); publish_truth: TRUTH messages (simulator only);
    io_thread_priority: ZeroMQ's I/O thread SCHED_FIFO at this priority (pacing.fifo_io_threads)."""

    bind: str = DEFAULT_BIND
    status_period_s: float = 0.1
    duration_s: float | None = None
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    plant: PlantConfig = field(default_factory=PlantConfig)
    sensors: SensorConfig | None = None
    seed: int = 0
    events_path: str | None = None
    publish_truth: bool = True
    io_thread_priority: int | None = None

    def __post_init__(self) -> None:
        endpoints(self.bind)
        if not (math.isfinite(self.status_period_s) and self.status_period_s > 0.0):
            raise ParameterError("status_period_s", self.status_period_s, "finite and > 0 s", "ServerConfig")
        if self.duration_s is not None and not (math.isfinite(self.duration_s) and self.duration_s > 0.0):
            raise ParameterError("duration_s", self.duration_s, "finite and > 0 s, or None", "ServerConfig")


class RobotServer:
    """SimulatedRobot(params, ...) behind ZeroMQ sockets, paced by the wall clock (module docstring).
    Binds at construction (endpoints: the actual addresses); run() serves until stop or duration."""

    def __init__(self, params: ArmParams, config: ServerConfig | None = None, *, x0: np.ndarray | None = None) -> None:
        self.params = params
        self.config = cfg = config if config is not None else ServerConfig()
        self.robot = SimulatedRobot(params, cfg.plant, cfg.sensors, cfg.seed, x0=x0)
        self.dt_s = self.robot.dt_plant_s
        self.robot.wait_until(self.dt_s)   # one step now: loads the compiled plant step before the clock runs
        truth = self.robot.truth()
        self.safety = DriverSafety(params, cfg.safety, truth.command_kpa, truth.t_s)
        self.layout = m.Layout(params.n_joints, 2 * params.n_actuated, tuple(self.robot.mocap_frames))
        self._events_file = None
        self._ctx = zmq.Context()
        fifo_io_threads(self._ctx, cfg.io_thread_priority)
        self._pub = self._ctx.socket(zmq.PUB)
        self._pull = self._ctx.socket(zmq.PULL)
        for s in (self._pub, self._pull):
            s.setsockopt(zmq.LINGER, 0)
        self._pub.setsockopt(zmq.SNDHWM, 20000)
        pub_at, pull_at = endpoints(cfg.bind)
        try:
            self._pub.bind(pub_at)
            self._pull.bind(pull_at)
        except zmq.ZMQError as exc:
            self.close()
            raise WireError("bind", f"{pub_at}, {pull_at}", f"free addresses ({exc})") from None
        self._pull_fd = (self._pull.getsockopt(zmq.FD),)    # readable when the socket's events may have changed
        self.endpoints = (self._pub.getsockopt_string(zmq.LAST_ENDPOINT),
                          self._pull.getsockopt_string(zmq.LAST_ENDPOINT))
        self.epoch_s = time.monotonic()
        self._seq = 0
        if cfg.events_path:
            self._events_file = open(cfg.events_path, "a")  # noqa: SIM115 (closed in close())
        self.events: list[dict] = []
        self._n_safety_events = 0
        self.counters = {"commands_received": 0, "commands_accepted": 0, "commands_refused": 0,
                         "command_gaps": 0, "last_command_seq": 0, "malformed": 0, "status_requests": 0,
                         "late_steps": 0, "max_lag_s": 0.0, "published": 0}
        self._overruns_unlogged, self._t_overrun_logged = 0, -math.inf

    # ---------------------------------------------------------------------------------------- helpers
    def now_s(self) -> float:
        """The robot clock: time.monotonic() − epoch [s]."""
        return time.monotonic() - self.epoch_s

    def _next(self) -> int:
        """The sequence number of the next message published."""
        self._seq += 1
        self.counters["published"] = self._seq
        return self._seq

    def _send(self, frames: list[bytes]) -> None:
        m.send_frames(self._pub, frames)     # copying: pyzmq's zero-copy frames cost more for small messages

    def _event(self, t_s: float, kind: str, detail: str = "", **data: float) -> None:
        doc = {"t_s": t_s, "wall_s": self.now_s(), "plant_t_s": self.robot.time_s(), "kind": kind, "detail": detail,
               **{k: v for k, v in data.items() if math.isfinite(v)}}
        self.events.append(doc)
        self._send(m.encode(m.Header(m.Kind.EVENT, self._next(), t_s, doc["wall_s"]), doc))
        if self._events_file is not None:
            self._events_file.write(json.dumps(doc) + "\n")
            self._events_file.flush()

    def _flush_safety_events(self) -> None:
        new = self.safety.events[self._n_safety_events:]
        self._n_safety_events = len(self.safety.events)
        for ev in new:
            self._event(ev.t_s, ev.kind, ev.detail, quiet_s=ev.quiet_s, since_check_s=ev.since_check_s)

    def status(self, t_s: float) -> dict:
        """The STATUS document at plant time t_s: identity and layout of the robot, clock, counters, safety."""
        cfg = self.config.safety
        return {
            "schema": m.SCHEMA_VERSION, "robot": "nmpc-arm robot-sim", "params_name": self.params.name,
            "host": socket.gethostname(), "pid": os.getpid(), "epoch_monotonic_s": self.epoch_s,
            "commands_port": int(self.endpoints[1].rsplit(":", 1)[1]), "t_s": t_s, "wall_s": self.now_s(),
            "n_joints": self.layout.n_joints, "n_bladders": self.layout.n_bladders,
            "mocap_frames": list(self.layout.mocap_frames), "bladders": list(bladder_names(self.params)),
            "joint_names": list(self.params.joint_names), "dt_plant_s": self.dt_s, "truth": self.config.publish_truth,
            "state": self.safety.state, "setpoint_kpa": self.safety.setpoint_kpa.tolist(),
            "safety": {"hold_after_s": cfg.hold_after_s, "vent_after_s": cfg.vent_after_s,
                       "command_period_s": cfg.command_period_s, "safe_kpa": self.safety.safe_kpa.tolist()},
            "steps": int(round(self.robot.time_s() / self.dt_s)), "events": len(self.events),
            "cpu_s": time.process_time(), **self.counters,
        }

    def _publish_status(self, t_s: float) -> None:
        doc = self.status(t_s)
        self._send(m.encode(m.Header(m.Kind.STATUS, self._next(), t_s, self.now_s()), doc))

    # ---------------------------------------------------------------------------------------- commands
    def _handle(self, frames: list[bytes], t_s: float) -> None:
        try:
            h = m.unpack_header(frames[0])
            if h.kind == m.Kind.COMMAND:
                self._command(h, frames, t_s)
            elif h.kind == m.Kind.ESTOP:
                self.safety.estop(t_s)
            elif h.kind == m.Kind.VENT:
                self.safety.vent(t_s, "vent requested by the controller")
            elif h.kind == m.Kind.RESET:
                self.safety.reset(t_s)
            elif h.kind == m.Kind.STATUS_REQUEST:
                self.counters["status_requests"] += 1
                self._flush_safety_events()
                self._publish_status(self.robot.time_s())
            else:
                raise WireError("command kind", h.kind.name, "COMMAND, ESTOP, VENT, RESET or STATUS_REQUEST")
        except WireError as exc:
            self.counters["malformed"] += 1
            self._event(t_s, "malformed", str(exc))

    def _command(self, h: m.Header, frames: list[bytes], t_s: float) -> None:
        """A COMMAND drained at wall time t_s: checked, ACKed (stamp: the plant time it takes effect; sent:
        t_s, the time the driver took it) or REFUSED."""
        c = self.counters
        c["commands_received"] += 1
        last = c["last_command_seq"]
        if last and h.seq > last + 1:
            c["command_gaps"] += h.seq - last - 1
            self._event(t_s, "dropped_commands", f"command seq {last} → {h.seq}: {h.seq - last - 1} missing")
        elif last and h.seq <= last:
            self._event(t_s, "new_client", f"command seq restarted at {h.seq} (last {last})")
        c["last_command_seq"] = h.seq
        try:
            u = m.array(frames, 1, self.layout.n_bladders, "u_kpa")
        except WireError as exc:
            ok, reason = False, str(exc)
        else:
            ok, reason = self.safety.command(t_s, u)
        plant_t = self.robot.time_s()
        if ok:
            c["commands_accepted"] += 1
            self._send(m.encode(m.Header(m.Kind.ACK, self._next(), plant_t, t_s, h.seq, h.ref_s)))
        else:
            c["commands_refused"] += 1
            self._send(m.encode(m.Header(m.Kind.REFUSED, self._next(), plant_t, t_s, h.seq, h.ref_s), reason))

    def _drain(self, t_s: float) -> int:
        """Handle every message waiting on the command socket at wall time t_s; returns how many."""
        n = 0
        while (frames := m.receive_waiting(self._pull)) is not None:
            self._handle(frames, t_s)
            n += 1
        return n

    def _note_lag(self, t_s: float, lag_s: float) -> None:
        c = self.counters
        c["max_lag_s"] = max(c["max_lag_s"], lag_s)
        if lag_s > self.dt_s:
            c["late_steps"] += 1
            self._overruns_unlogged += 1
            if t_s - self._t_overrun_logged >= 1.0:
                self._event(t_s, "overrun", f"{self._overruns_unlogged} plant steps started more than one step "
                                            f"late (this one by {1e3 * lag_s:.2f} ms)")
                self._overruns_unlogged, self._t_overrun_logged = 0, t_s

    def _serve_until(self, deadline_monotonic_s: float) -> None:
        """Wait for the wall clock to reach deadline_monotonic_s (time.monotonic()), taking each command the
        moment it arrives: drained, checked, answered (ACK's sent_s is its arrival) and its set-point in
        force for the plant's next step, as a valve driver writes a set-point when it gets one rather
        than at its own next cycle. select() on the socket's notification descriptor sleeps with
        sub-millisecond timeouts (zmq.poll's are whole milliseconds); the descriptor is edge-triggered,
        so the socket's events are read (receive_waiting) before every sleep."""
        while True:
            now = time.monotonic()
            if now >= deadline_monotonic_s:
                return
            if self._drain(now - self.epoch_s):
                self.safety.update(now - self.epoch_s)
                self._flush_safety_events()
                continue
            select.select(self._pull_fd, (), (), deadline_monotonic_s - now)

    # ---------------------------------------------------------------------------------------- the loop
    def run(self, stop: threading.Event | None = None) -> dict:
        """Serve in real time until stop is set or duration_s of plant time has passed; returns the final
        STATUS. The robot clock is set to read the plant time now (the epoch is reset)."""
        stop = stop if stop is not None else threading.Event()
        robot, dt, safety = self.robot, self.dt_s, self.safety
        gc.collect()
        gc.freeze()          # what exists now is never scanned again
        gc.disable()         # no collector pauses inside the loop
        self.epoch_s = time.monotonic() - robot.time_s()    # the robot clock reads the plant time now
        self._event(robot.time_s(), "start", f"{self.params.name}: plant step {dt:.6g} s, readings "
                                             f"{self.endpoints[0]}, commands {self.endpoints[1]}")
        pending = robot.poll()
        setpoint = safety.setpoint_kpa
        k, next_status = 0, 0.0
        try:
            while not stop.is_set():
                t_k = robot.time_s()
                if self.config.duration_s is not None and t_k >= self.config.duration_s - 1e-9:
                    break
                self._serve_until(self.epoch_s + t_k)
                now = self.now_s()
                self._note_lag(now, now - t_k)
                for r in pending:
                    self._send(m.encode_reading(self._next(), r, now))
                if self.config.publish_truth:
                    self._send(m.encode_truth(self._next(), robot.truth(), now))
                self._drain(now)
                safety.update(now)
                self._flush_safety_events()
                if safety.setpoint_kpa is not setpoint:
                    setpoint = safety.setpoint_kpa
                    robot.send_command(setpoint)
                if t_k >= next_status:
                    self._publish_status(t_k)
                    next_status = t_k + self.config.status_period_s
                k += 1
                robot.wait_until(k * dt)
                pending = robot.poll()
        finally:
            gc.enable()
            t_end = robot.time_s()
            self._event(self.now_s(), "stop", f"after {k} plant steps, {self.counters['late_steps']} late")
            final = self.status(t_end)
            self._publish_status(t_end)
        return final

    def close(self) -> None:
        for s in (self._pub, self._pull):
            s.close(0)
        self._ctx.term()
        if self._events_file is not None:
            self._events_file.close()
            self._events_file = None


__all__ = ["DEFAULT_BIND", "RobotServer", "ServerConfig", "endpoints"]
