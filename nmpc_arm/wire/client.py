"""``ZmqRobot``: a robot in another process (robot-sim, or a valve/sensor driver speaking the wire schema)
behind the Robot protocol, so run_robot_loop drives it as it drives the simulator.

The client reads the robot's clock: time_s() = time.monotonic() − the robot's epoch (from its STATUS;
the robot must run on this host, where CLOCK_MONOTONIC is one clock for every process). Readings are
received by ZeroMQ's I/O thread; the client drains them whenever it polls or waits (wait_until sleeps in
zmq.poll, so it wakes as messages arrive), and checks each:
  - sequence numbers: every message the robot publishes has the next seq; a gap counts as dropped;
  - stale: a reading that left the robot already old (published more than stale_after_s after it was
    sampled: the robot, or its sensor pipeline, lagging), or older than the last reading of its kind, is
    flagged (counted, logged with its seq). It is still delivered, stamped with its true sampling time:
    the estimators fuse in sampling order, reject what is older than their filter time and apply their
    own outage limits to sampling times, so withholding data would only starve them;
  - late: a reading published more than late_after_s before a poll that did not deliver it (it missed
    a tick) is counted and logged; it is still delivered at the next poll;
  - shed: when the controller has fallen behind, a poll delivers only the joint-sensor readings (MOCAP,
    ACCEL) sampled within shed_after_s of the newest of their kind; the older ones are counted and
    logged, not delivered (fusing a backlog of mocap fits would make the next tick later still: a spiral
    the robot's watchdog ends). Pressures are all delivered. A controller that keeps up at ≥ 100 Hz
    never sheds (its polls span less than shed_after_s); shed_after_s None: never.
Commands carry a sequence number and the newest delivered reading (ref_seq, ref_s); the robot answers
every command with ACK (applied: the plant time it takes effect, the wall time it was applied) or REFUSED
(with the reason). End-to-end latency = ACK's sent_s − the command's ref_s: from the newest reading
leaving the robot to the command taken by the driver (robot-sim takes a command the moment it arrives;
its plant applies it at its next 1/1200 s step: plant_latencies_s). wait_until counts a missed deadline
when it is entered after its target (the tick's work overran the period) and records every wake-up's
lateness (jitter).

after_send: an optional callable run right after each command has left (e.g. the RTI controller's
preparation phase: control.phases.split_phases), so its time overlaps the wait for the next readings.
while_waiting: an optional callable (t_s, readings) run inside wait_until with the readings received
since the last poll (or the last call) whenever a joint-sensor reading (MOCAP, ACCEL) is among them: an
estimator fuses them in the waiting time (estimation.early.EarlyFusion.absorb), so the next tick only
predicts. They are still delivered by the next poll (never shed: they cost nothing more).

Waiting (wait_until): zmq.poll with a timeout while more than 2 ms are left (it wakes as messages
arrive), then time.sleep to spin_s before the target, then a busy spin to the target; while_waiting runs
only while more than fuse_before_s (0.5 ms) is left (later readings wait for the tick). time.sleep wakes
within the thread's timer slack (50 µs by default on Linux; wire.pacing.set_timer_slack lowers it).
CPU time: every poll, send, end of after_send and wait_until entry records time.thread_time() of the
calling thread (cpu_marks), so a run's CPU per tick phase is known whatever the machine's load.
"""

from __future__ import annotations

import math
import re
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import zmq

from ..errors import WireError
from ..params import ArmParams
from ..robot import CommandCheck, TrueState, bladder_names
from ..signals import Reading
from . import messages as m
from .pacing import fifo_io_threads

_SHED_KINDS = frozenset((m.Kind.MOCAP, m.Kind.ACCEL))
MAX_EVENTS = 2000  # the client's own events kept in ZmqRobot.events (later ones only counted)
# cpu_marks codes: what the calling thread was entering when its CPU time was read
CPU_POLL, CPU_SEND, CPU_PREPARED, CPU_WAIT = 0, 1, 2, 3


@dataclass
class ClientCounters:
    """What the client counted (all since it connected)."""

    received: int = 0            # messages from the robot
    dropped: int = 0             # sequence numbers never received
    readings_delivered: int = 0
    late_readings: int = 0
    stale_readings: int = 0
    shed_readings: int = 0
    malformed: int = 0
    commands_sent: int = 0
    commands_not_sent: int = 0   # the socket could not take them (robot gone, queue full)
    acks: int = 0
    refused: int = 0
    missed_deadlines: int = 0
    events_not_kept: int = 0


@dataclass(frozen=True)
class ClientEvent:
    """t_s [s] robot clock; kind: 'dropped', 'stale', 'late', 'shed', 'refused', 'missed_deadline', 'not_sent',
    'malformed', or 'robot:<kind>' for an event the robot published; seq: the message concerned (or 0)."""

    t_s: float
    kind: str
    detail: str = ""
    seq: int = 0
    data: dict = field(default_factory=dict)   # a robot event's further fields (e.g. quiet_s, plant_t_s)


@dataclass(frozen=True)
class Accounting:
    """Every message of a session, accounted for by sequence numbers (ZmqRobot.sync).

    first_seq..last_seq: the robot's messages seen (received + dropped = last − first + 1); commands_sent,
    acked, refused, unanswered (= sent − acked − refused); robot_command_gaps: command seqs the robot
    missed; late / stale readings, missed deadlines (client counts)."""

    first_seq: int
    last_seq: int
    received: int
    dropped: int
    commands_sent: int
    acked: int
    refused: int
    unanswered: int
    robot_commands_received: int
    robot_command_gaps: int
    late_readings: int
    stale_readings: int
    missed_deadlines: int

    @property
    def complete(self) -> bool:
        """No message lost either way, every command answered."""
        return self.dropped == 0 and self.unanswered == 0 and self.robot_command_gaps == 0


_ADDRESS = re.compile(r"^tcp://([^:/]+):(\d+)$")


class ZmqRobot:
    """The Robot protocol (params, time_s, send_command, poll, wait_until) over the wire schema.

    params: the arm (must match the robot's STATUS: joints, bladders); address: the robot's readings
    endpoint 'tcp://HOST:PORT' (commands go to its announced commands_port); connect_timeout_s [s]: how
    long to wait for its first STATUS; stale_after_s, late_after_s, shed_after_s [s]: see the module
    docstring; after_send, while_waiting: see the module docstring; spin_s [s]: the last part of every
    wait is a busy spin; fuse_before_s [s]: while_waiting runs only while at least this much of a wait
    is left (it then ends before the target: a fusion costs ≈ 0.3 ms); io_thread_priority: ZeroMQ's I/O
    thread SCHED_FIFO at this priority (pacing.fifo_io_threads; None: as the creating thread).
    Use connect() to get a ZmqSimRobot (with truth()) from a simulator that publishes TRUTH.
    """

    def __init__(self, params: ArmParams, address: str, *, connect_timeout_s: float = 5.0,
                 stale_after_s: float = 0.020, late_after_s: float = 1e-3, shed_after_s: float | None = 0.010,
                 after_send: Callable[[], object] | None = None,
                 while_waiting: Callable[[float, list[Reading]], object] | None = None,
                 spin_s: float = 1e-4, fuse_before_s: float = 5e-4,
                 io_thread_priority: int | None = None) -> None:
        match = _ADDRESS.match(address)
        if not match:
            raise WireError("address", address, "tcp://HOST:PORT")
        self.params, self.address = params, address
        self._check = CommandCheck(params)      # check_command with the limits computed once
        self.stale_after_s, self.late_after_s = float(stale_after_s), float(late_after_s)
        self.shed_after_s = None if shed_after_s is None else float(shed_after_s)
        self.after_send = after_send
        self.while_waiting = while_waiting
        self.spin_s, self.fuse_before_s = float(spin_s), float(fuse_before_s)
        self.after_send_s: list[float] = []
        self.cpu_marks: list[tuple[int, float]] = []            # (CPU_* code, thread CPU time [s])
        self._offered = 0                                        # queued readings given to while_waiting
        self.counters = ClientCounters()
        self.events: list[ClientEvent] = []
        self.status: dict | None = None
        self.epoch_s = math.nan
        self.layout: m.Layout | None = None
        self._truth_frames: tuple[m.Header, list[bytes]] | None = None
        self._queue: list[tuple[m.Header, Reading]] = []
        self._last_stamp: dict[m.Kind, float] = {}
        self._next_seq: int | None = None
        self.first_seq = 0
        self._last_poll_s = -math.inf
        self._ref = (0, math.nan)            # newest delivered reading: (seq, sent_s)
        self._cmd_seq = 0
        self.sent: list[tuple[int, float, float]] = []          # (seq, sent_s, ref_s) per command
        self.acks: dict[int, tuple[float, float]] = {}          # seq -> (plant time in effect, applied wall time)
        self.refusals: dict[int, str] = {}
        self.waits: list[tuple[float, float, float]] = []       # (target, entered, returned) per wait_until
        self._status_requests = 0
        self.safe_reason: str | None = None   # set when the robot reports a vent / e-stop, cleared by its reset

        self._ctx = zmq.Context()
        fifo_io_threads(self._ctx, io_thread_priority)
        self._sub = self._ctx.socket(zmq.SUB)
        self._sub.setsockopt(zmq.LINGER, 0)
        self._sub.setsockopt(zmq.RCVHWM, 20000)
        self._sub.setsockopt(zmq.SUBSCRIBE, b"")
        self._sub.connect(address)
        self._push = None
        try:
            self._await(lambda: self.status is not None, connect_timeout_s, "a STATUS message")
            self._adopt(self.status, match.group(1))
        except BaseException:
            self.close(vent=False)
            raise

    # ----------------------------------------------------------------------------------- connection
    def _adopt(self, status: dict, host: str) -> None:
        if status.get("host") != socket.gethostname():
            raise WireError("robot host", status.get("host"),
                            f"this host ({socket.gethostname()}): the client reads the robot's CLOCK_MONOTONIC "
                            "(docs/hardware.md: clocks across hosts)")
        p = self.params
        want = (p.n_joints, 2 * p.n_actuated, list(bladder_names(p)))
        got = (status.get("n_joints"), status.get("n_bladders"), status.get("bladders"))
        if got != want:
            raise WireError("robot layout (n_joints, n_bladders, bladders)", got, f"{want} (params '{p.name}')")
        self.layout = m.Layout(p.n_joints, 2 * p.n_actuated, tuple(status.get("mocap_frames", ())))
        self.epoch_s = float(status["epoch_monotonic_s"])
        self._push = self._ctx.socket(zmq.PUSH)
        self._push.setsockopt(zmq.LINGER, 200)
        self._push.setsockopt(zmq.SNDHWM, 1000)
        self._push.setsockopt(zmq.IMMEDIATE, 1)    # queue only to a connected robot
        self._push.connect(f"tcp://{host}:{int(status['commands_port'])}")

    def _await(self, done: Callable[[], bool], timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not done():
            left = deadline - time.monotonic()
            if left <= 0.0:
                raise WireError("robot", self.address, f"{what} within {timeout_s:g} s")
            if self._sub.poll(max(1, int(min(left, 0.05) * 1e3))):
                self._drain()

    # ----------------------------------------------------------------------------------- receiving
    def _note(self, t_s: float, kind: str, detail: str = "", seq: int = 0, data: dict | None = None) -> None:
        if len(self.events) < MAX_EVENTS or kind.startswith("robot:"):   # the robot's events are always kept
            self.events.append(ClientEvent(t_s, kind, detail, seq, data or {}))
        else:
            self.counters.events_not_kept += 1

    def _drain(self) -> None:
        while (frames := m.receive_waiting(self._sub)) is not None:
            self._receive(frames, time.monotonic() - self.epoch_s)

    def _receive(self, frames: list[bytes], t_s: float) -> None:
        c = self.counters
        try:
            h = m.unpack_header(frames[0])
        except WireError as exc:
            c.malformed += 1
            self._note(t_s, "malformed", str(exc))
            return
        c.received += 1
        if self._next_seq is None:
            self.first_seq = h.seq
        elif h.seq > self._next_seq:
            c.dropped += h.seq - self._next_seq
            self._note(t_s, "dropped", f"robot seq {self._next_seq}..{h.seq - 1} never arrived", self._next_seq)
        elif h.seq < self._next_seq:
            self._note(t_s, "malformed", f"robot seq went back from {self._next_seq - 1} to {h.seq}", h.seq)
        self._next_seq = h.seq + 1
        if self.layout is None and h.kind != m.Kind.STATUS:
            return
        try:
            self._dispatch(h, frames, t_s)
        except WireError as exc:
            c.malformed += 1
            self._note(t_s, "malformed", str(exc), h.seq)

    def _dispatch(self, h: m.Header, frames: list[bytes], t_s: float) -> None:
        c, k = self.counters, h.kind
        if k in m.READING_KINDS:
            reading = m.decode_reading(h, frames, self.layout)
            age, last = h.sent_s - h.stamp_s, self._last_stamp.get(k, -math.inf)
            if age > self.stale_after_s or h.stamp_s < last:
                c.stale_readings += 1
                why = (f"published {1e3 * age:.2f} ms after it was taken" if age > self.stale_after_s
                       else "older than the previous one")
                self._note(t_s, "stale", f"{k.name} taken at {h.stamp_s:.6f} s: {why}", h.seq)
            self._last_stamp[k] = max(last, h.stamp_s)
            self._queue.append((h, reading))
        elif k == m.Kind.TRUTH:
            self._truth_frames = (h, frames)     # decoded when truth() asks
        elif k == m.Kind.ACK:
            c.acks += 1
            self.acks[h.ref_seq] = (h.stamp_s, h.sent_s)
        elif k == m.Kind.REFUSED:
            c.refused += 1
            self.refusals[h.ref_seq] = m.text(frames)
            self._note(t_s, "refused", m.text(frames), h.ref_seq)
        elif k == m.Kind.EVENT:
            doc = m.json_payload(frames)
            kind, detail = str(doc.get("kind")), str(doc.get("detail", ""))
            data = {k: v for k, v in doc.items() if k not in ("t_s", "kind", "detail")}
            self._note(h.stamp_s, f"robot:{kind}", detail, h.seq, data)
            if kind in ("vent", "estop"):
                self.safe_reason = f"{kind} at {h.stamp_s:.4f} s: {detail}"
            elif kind == "reset":
                self.safe_reason = None
        elif k == m.Kind.STATUS:
            self.status = m.json_payload(frames)
        else:
            raise WireError("robot message kind", k.name, "a robot → controller kind")

    # ----------------------------------------------------------------------------------- Robot
    def time_s(self) -> float:
        """The robot's clock [s] (time.monotonic() − its epoch)."""
        return time.monotonic() - self.epoch_s

    def poll(self) -> list[Reading]:
        """The readings received since the last poll, in order of arrival; never blocks."""
        self.cpu_marks.append((CPU_POLL, time.thread_time()))
        self._drain()
        t, prev = self.time_s(), self._last_poll_s
        out = []
        keep_from = {}
        if self.shed_after_s is not None:
            for h, _ in self._queue:
                if h.kind in _SHED_KINDS:
                    keep_from[h.kind] = max(keep_from.get(h.kind, -math.inf), h.stamp_s - self.shed_after_s)
        shed = 0
        for i, (h, reading) in enumerate(self._queue):
            if i >= self._offered and h.kind in keep_from and h.stamp_s < keep_from[h.kind]:
                shed += 1
                continue
            if h.sent_s + self.late_after_s <= prev:
                self.counters.late_readings += 1
                self._note(t, "late", f"{h.kind.name} published at {h.sent_s:.6f} s missed the poll at {prev:.6f} s",
                           h.seq)
            if not h.sent_s <= self._ref[1]:
                self._ref = (h.seq, h.sent_s)
            out.append(reading)
        self._queue.clear()
        self._offered = 0
        if shed:
            self.counters.shed_readings += shed
            self._note(t, "shed", f"{shed} joint-sensor readings older than {1e3 * self.shed_after_s:g} ms before the "
                                  "newest of their kind: the controller is behind")
        self.counters.readings_delivered += len(out)
        self._last_poll_s = t
        return out

    def send_command(self, u_kpa: np.ndarray) -> None:
        """check_command, then COMMAND (seq, the last poll's time, the newest delivered reading); then
        after_send, if set. A command the socket cannot take is counted and logged, not raised. WireError
        once the robot has reported a vent or an e-stop (it refuses commands until rearm())."""
        self.cpu_marks.append((CPU_SEND, time.thread_time()))
        u = self._check(u_kpa)
        if self.safe_reason is not None:
            raise WireError("robot state", "SAFE", f"ACTIVE: the robot went to its safe set ({self.safe_reason}); "
                            "rearm() it and reset the controller from its set-point")
        seq, now = self._cmd_seq + 1, self.time_s()
        ref_seq, ref_s = self._ref
        frames = m.encode(m.Header(m.Kind.COMMAND, seq, self._last_poll_s, now, ref_seq, ref_s), u)
        try:
            m.send_frames(self._push, frames, zmq.NOBLOCK)
        except zmq.Again:
            self.counters.commands_not_sent += 1
            self._note(now, "not_sent", "the command socket did not take the command (robot gone or queue full)")
        else:
            self._cmd_seq = seq
            self.counters.commands_sent += 1
            self.sent.append((seq, now, ref_s))
        if self.after_send is not None:
            t0 = time.perf_counter()
            self.after_send()
            self.after_send_s.append(time.perf_counter() - t0)
        self.cpu_marks.append((CPU_PREPARED, time.thread_time()))

    def wait_until(self, t_s: float) -> None:
        """Return at t_s [s] on the robot clock, receiving meanwhile; a call entered after t_s is a
        missed deadline."""
        t = float(t_s)
        if not math.isfinite(t):
            raise WireError("wait_until t_s", t_s, "a finite time")
        self.cpu_marks.append((CPU_WAIT, time.thread_time()))
        entered = self.time_s()
        if entered > t:
            self.counters.missed_deadlines += 1
            self._note(entered, "missed_deadline", f"due {t:.6f} s, {1e3 * (entered - t):.3f} ms late")
        self._drain()
        while (left := t - self.time_s()) > 0.0:
            if left > self.fuse_before_s and self._offer():    # fused in the waiting time: the time left changed
                continue
            if left > 2e-3:
                if self._sub.poll(int((left - 1e-3) * 1e3)):
                    self._drain()
            elif left > self.spin_s:
                time.sleep(left - self.spin_s)
                self._drain()
        self.waits.append((t, entered, self.time_s()))

    def _offer(self) -> bool:
        """Give while_waiting the readings queued since the last offer if a joint-sensor one is among them;
        True when it was called."""
        if self.while_waiting is None or len(self._queue) == self._offered:
            return False
        new = self._queue[self._offered:]
        if not any(h.kind in _SHED_KINDS for h, _ in new):
            return False
        self._offered = len(self._queue)
        self.while_waiting(self.time_s(), [r for _, r in new])
        return True

    # ----------------------------------------------------------------------------------- robot control
    def _control(self, kind: m.Kind) -> None:
        now = self.time_s()
        self._push.send_multipart(m.encode(m.Header(kind, 0, now, now)))

    def estop(self) -> None:
        """Emergency stop: the robot vents to its safe set at once and refuses commands until rearm()."""
        self._control(m.Kind.ESTOP)

    def vent(self) -> None:
        """Ask the robot to go to its safe set (latched until rearm())."""
        self._control(m.Kind.VENT)

    def rearm(self) -> None:
        """RESET: the robot leaves the safe state; its next valid command arms it."""
        self._control(m.Kind.RESET)

    def sync(self, timeout_s: float = 2.0) -> Accounting:
        """Ask for a STATUS and wait for one that has seen every command sent; the session's Accounting."""
        self._control(m.Kind.STATUS_REQUEST)
        self._status_requests += 1
        self.status = None
        last = self._cmd_seq
        self._await(lambda: self.status is not None and self.status.get("last_command_seq", 0) >= last,
                    timeout_s, f"a STATUS covering command {last}")
        s, c = self.status, self.counters
        return Accounting(self.first_seq, (self._next_seq or 1) - 1, c.received, c.dropped, c.commands_sent,
                          sum(1 for q, *_ in self.sent if q in self.acks),
                          sum(1 for q, *_ in self.sent if q in self.refusals),
                          sum(1 for q, *_ in self.sent if q not in self.acks and q not in self.refusals),
                          int(s["commands_received"]), int(s["command_gaps"]), c.late_readings, c.stale_readings,
                          c.missed_deadlines)

    def latencies_s(self) -> np.ndarray:
        """End-to-end latency [s] of each applied command with a reference reading: the robot's applied
        time − ref_s (the newest delivered reading's publish time)."""
        out = [self.acks[q][1] - ref for q, _, ref in self.sent if q in self.acks and math.isfinite(ref)]
        return np.asarray(out, dtype=float)

    def plant_latencies_s(self) -> np.ndarray:
        """End-to-end latency [s] to the plant step that applies each command (ACK's stamp_s, robot-sim's
        plant time, − ref_s): what latencies_s() adds up to at the simulated plant's 1/1200 s zero-order
        hold; a real valve driver writes the set-point when it takes it."""
        out = [self.acks[q][0] - ref for q, _, ref in self.sent if q in self.acks and math.isfinite(ref)]
        return np.asarray(out, dtype=float)

    def send_latencies_s(self) -> np.ndarray:
        """The controller's part of the end-to-end latency [s] per command with a reference reading: the
        command's send time − ref_s (transport to the robot and its driver's step not included)."""
        return np.asarray([sent - ref for _, sent, ref in self.sent if math.isfinite(ref)], dtype=float)

    def close(self, vent: bool = True) -> None:
        """vent (VENT: the robot to its safe set) if asked, then close the sockets."""
        if self._push is not None:
            if vent:
                try:
                    self._control(m.Kind.VENT)
                except zmq.ZMQError:
                    pass
            self._push.close()
            self._push = None
        if not self._sub.closed:
            self._sub.close(0)
        self._ctx.term()

    def __enter__(self) -> ZmqRobot:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class ZmqSimRobot(ZmqRobot):
    """A ZmqRobot whose robot is a simulator that publishes TRUTH: truth() is the latest one received
    (at most one plant step old while the client keeps up), for logging and the oracle estimator."""

    def __init__(self, params: ArmParams, address: str, **kw) -> None:
        super().__init__(params, address, **kw)
        try:
            self._await(lambda: self._truth_frames is not None, kw.get("connect_timeout_s", 5.0), "a TRUTH message")
        except BaseException:
            self.close(vent=False)
            raise

    def truth(self) -> TrueState:
        h, frames = self._truth_frames
        return m.decode_truth(h, frames, self.layout)


def connect(params: ArmParams, address: str, **kw) -> ZmqRobot:
    """A ZmqSimRobot if the robot at address publishes TRUTH (its STATUS says so), else a ZmqRobot;
    keywords of ZmqRobot."""
    probe = ZmqRobot(params, address, connect_timeout_s=kw.get("connect_timeout_s", 5.0))
    truth = bool(probe.status.get("truth"))
    probe.close(vent=False)
    return (ZmqSimRobot if truth else ZmqRobot)(params, address, **kw)


__all__ = ["CPU_POLL", "CPU_PREPARED", "CPU_SEND", "CPU_WAIT", "Accounting", "ClientCounters", "ClientEvent",
           "ZmqRobot", "ZmqSimRobot", "connect"]
