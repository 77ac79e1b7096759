"""The robot across a process boundary (nmpc_arm.wire): schema, driver-side safety, and bounded loopback runs
against `nmpc-arm robot-sim` child processes (127.0.0.1, free ports, always stopped)."""

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pinocchio as pin
import pytest
import zmq

from nmpc_arm.errors import PressureLimitError, WireError
from nmpc_arm.params import resolve_params
from nmpc_arm.pneumatics import ArmPneumatics
from nmpc_arm.robot import TrueState, bladder_names
from nmpc_arm.runner import GoalSchedule, run_robot_loop
from nmpc_arm.signals import ControlStep, MocapReading, PressureReading
from nmpc_arm.wire import messages as m
from nmpc_arm.wire.client import ZmqRobot, ZmqSimRobot, connect
from nmpc_arm.wire.process import robot_sim
from nmpc_arm.wire.safety import DriverSafety, SafetyConfig

ARM = "king_louie_arm"
DT_PLANT = 1.0 / 1200.0
# Where this process may (root), the loopback runs put robot-sim (and a controller process) SCHED_FIFO, ahead
# of the machine's other jobs: these tests are about the stream and the watchdog, not about a loaded machine
# stalling a process for longer than the watchdog allows.
ROOT = hasattr(os, "geteuid") and os.geteuid() == 0
FIFO = ["--rt-priority", "1"] if ROOT else []


@pytest.fixture(scope="module")
def params():
    return resolve_params(ARM)


def wait_for(robot, condition, timeout_s: float = 5.0) -> None:
    """Let the robot receive (5 ms at a time) until condition() holds; fail after timeout_s."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, "condition not met in time"
        robot.wait_until(robot.time_s() + 0.005)
        robot.poll()


# ------------------------------------------------------------------------------------------ schema

def test_messages_round_trip_bit_for_bit_and_bad_headers_are_refused(params):
    layout = m.Layout(params.n_joints, 10, ("link1", "link4"))
    rng = np.random.default_rng(3)
    p = PressureReading(1.25, rng.normal(size=10))
    quat = rng.normal(size=(2, 4))
    quat[1] = np.nan
    mc = MocapReading(2.5, layout.mocap_frames, quat, np.array([True, False]))
    for r in (p, mc):
        frames = m.encode_reading(7, r, 3.0)
        h = m.unpack_header(frames[0])
        assert (h.seq, h.stamp_s, h.sent_s, len(frames[0])) == (7, r.t_s, 3.0, 48)
        back = m.decode_reading(h, frames, layout)
        assert type(back) is type(r) and back.t_s == r.t_s
    back = m.decode_reading(m.unpack_header(m.encode_reading(1, p, 0.0)[0]), m.encode_reading(1, p, 0.0), layout)
    assert np.array_equal(back.p_kpa, p.p_kpa)                      # float64 bit for bit
    frames = m.encode_reading(1, mc, 0.0)
    back = m.decode_reading(m.unpack_header(frames[0]), frames, layout)
    assert np.array_equal(back.quat_xyzw, quat, equal_nan=True) and back.valid.tolist() == [True, False]
    n = params.n_joints
    truth = TrueState(0.5, rng.normal(size=n), rng.normal(size=n), rng.normal(size=10), rng.normal(size=10), 0.25, 3)
    frames = m.encode_truth(9, truth, 0.6)
    t2 = m.decode_truth(m.unpack_header(frames[0]), frames, layout)
    assert np.array_equal(t2.q_rad, truth.q_rad) and np.array_equal(t2.command_kpa, truth.command_kpa)
    assert (t2.payload_kg, t2.limit_violations) == (0.25, 3)

    good = frames[0]
    with pytest.raises(WireError, match="magic"):
        m.unpack_header(b"XXXX" + good[4:])
    with pytest.raises(WireError, match="schema version"):
        m.unpack_header(good[:4] + (2).to_bytes(2, "little") + good[6:])
    with pytest.raises(WireError, match="kind"):
        m.unpack_header(good[:6] + (99).to_bytes(2, "little") + good[8:])
    with pytest.raises(WireError, match="header size"):
        m.unpack_header(good[:40])
    with pytest.raises(WireError, match="p_kpa size"):
        m.decode_reading(m.unpack_header(m.encode_reading(1, p, 0.0)[0]), [good, np.zeros(9).tobytes()], layout)


# ------------------------------------------------------------------------------------------ driver-side safety

def test_driver_safety_limits_slew_watchdog_estop_and_reset(params):
    lo, hi = ArmPneumatics(params).pressure_limits_kpa()
    names = bladder_names(params)
    s = DriverSafety(params, SafetyConfig(), np.zeros(10), 0.0)
    u = np.zeros(10)
    u[2] = hi[2] + 0.5
    ok, reason = s.command(0.01, u)
    assert not ok and names[2] in reason and f"{hi[2]:.6g}" in reason and s.state == "IDLE"
    u = np.zeros(10)
    u[4] = 2.0 + 1e-6                # slew 600 kPa/s × 1/300 s = 2 kPa per command
    ok, reason = s.command(0.01, u)
    assert not ok and "slew" in reason and names[4] in reason
    u[4] = 2.0
    assert s.command(0.02, u) == (True, "") and s.state == "ACTIVE"
    s.update(0.02 + 0.0499)
    assert s.state == "ACTIVE"
    s.update(0.02 + 0.050)
    assert s.state == "HOLD" and np.array_equal(s.setpoint_kpa, u)      # holds the last set-point
    s.update(0.02 + 0.1999)
    assert s.state == "HOLD"
    s.update(0.02 + 0.200)
    assert s.state == "SAFE" and np.array_equal(s.setpoint_kpa, lo)      # vented: every bladder at p_min
    assert s.command(0.3, lo)[0] is False                                # latched
    s.reset(0.31)
    assert s.state == "IDLE" and s.command(0.32, lo + 1.0)[0] and s.state == "ACTIVE"
    s.estop(0.33)
    assert s.state == "SAFE" and np.array_equal(s.setpoint_kpa, lo)
    kinds = [e.kind for e in s.events]
    assert kinds == ["refused", "refused", "armed", "hold", "vent", "refused", "reset", "armed", "estop"]
    watchdog = [(e.t_s, e.quiet_s, e.since_check_s) for e in s.events if e.kind in ("hold", "vent")]
    assert watchdog == [(0.02 + 0.050, pytest.approx(0.050), pytest.approx(0.0001)),
                        (0.02 + 0.200, pytest.approx(0.200), pytest.approx(0.0001))]


# ------------------------------------------------------------------------------------------ loopback runs

class _Ramp:
    """Pressures up by 1 kPa per tick (within the 2 kPa slew) to 20 kPa, then held."""

    name, dt_s = "ramp", 1.0 / 300.0

    def reset(self, estimate, u_prev_kpa=None):
        self.u = np.array(u_prev_kpa, dtype=float)

    def step(self, t_s, estimate, goal_rad):
        self.u = np.minimum(self.u + 1.0, 20.0)
        return ControlStep(self.u.copy())


@pytest.mark.timeout(90)
def test_a_short_run_accounts_for_every_message_and_the_readings_arrive_intact(params):
    # The watchdog times are long and nothing is shed here: this test is about the stream arriving whole,
    # not about a test process that the machine's load stalls. The readings are checked against the true
    # angles logged at the ticks, which needs a robot that keeps its plant on the wall clock (FIFO).
    with robot_sim(["--params", ARM, "--hold-after", "1", "--vent-after", "5", *FIFO]) as rp:
        robot = connect(params, rp.address, shed_after_s=None)
        try:
            assert isinstance(robot, ZmqSimRobot)
            ctrl = _Ramp()
            log = run_robot_loop(robot, ctrl, GoalSchedule.constant(np.zeros(5)), 1.5, estimator=None)
            acc = robot.sync()
            truth = robot.truth()
            not_sent = robot.counters.commands_not_sent
        finally:
            robot.close()
    ticks = len(log["t_s"])
    assert ticks == 450
    assert acc.complete and acc.dropped == 0 and acc.unanswered == 0
    # Every command accounted for: sent and acknowledged, or counted as not taken by the socket (a robot
    # process the machine's load stalled for a moment); the latter stays rare.
    assert acc.commands_sent == acc.acked == acc.robot_commands_received == ticks - not_sent
    assert not_sent <= 0.01 * ticks
    assert acc.received == acc.last_seq - acc.first_seq + 1
    assert np.array_equal(truth.command_kpa, ctrl.u)        # the command the plant follows, bit for bit
    # Every reading of the interval arrived once, in order: 1 kHz pressures on the 1.2 kHz plant grid are
    # 1 or 2 plant steps apart, 300 Hz mocap exactly 4.
    steps_p = np.round(np.diff(log["pressure_t_s"]) / DT_PLANT, 6)
    steps_m = np.round(np.diff(log["mocap_t_s"]) / DT_PLANT, 6)
    assert set(steps_p) <= {1.0, 2.0} and set(steps_m) == {4.0}
    # Pressure readings = truth + the sensor's noise (std 0.3 kPa) once the pressures have settled.
    late = log["t_s"] - log["t_s"][0] > 0.8
    d = (log["p_meas_kpa"] - log["p_true_kpa"])[late]
    assert abs(d.mean()) < 0.03 and 0.27 < d.std() < 0.33
    # Mocap orientations = the frames' world orientations at the true angles, rotated by noise of
    # 0.2° per axis: RMS angle 0.2°·√3 = 0.346°.
    model = params.build_model()
    data = model.createData()
    ids = [model.getFrameId(f) for f in log["mocap_frames"]]
    angles = []
    tm = log["mocap_t_s"]
    for k in np.flatnonzero(tm - log["t_s"][0] > 0.8):
        q = np.array([np.interp(tm[k], log["t_s"], log["q_true_rad"][:, j]) for j in range(params.n_joints)])
        pin.framesForwardKinematics(model, data, q)
        for i, fid in enumerate(ids):
            if log["mocap_valid"][k, i]:
                x, y, z, w = log["mocap_quat_xyzw"][k, i]
                meas = pin.Quaternion(w, x, y, z).toRotationMatrix()
                angles.append(np.linalg.norm(pin.log3(data.oMf[fid].rotation.T @ meas)))
    rms_deg = math.degrees(math.sqrt(np.mean(np.square(angles))))
    assert len(angles) > 500 and 0.31 < rms_deg < 0.38


_CONTROLLER = """
import sys
import numpy as np
from nmpc_arm.params import resolve_params
from nmpc_arm.wire.client import ZmqRobot
from nmpc_arm.wire.pacing import set_fifo_priority
if sys.argv[3] == "fifo":
    set_fifo_priority(1)
robot = ZmqRobot(resolve_params(sys.argv[1]), sys.argv[2])
u, t0, k = np.zeros(10), robot.time_s(), 0
while True:
    k += 1
    robot.wait_until(t0 + k / 300.0)
    robot.poll()
    u = np.minimum(u + 1.0, 20.0)
    robot.send_command(u)
"""


@pytest.mark.timeout(90)
def test_the_robot_takes_a_command_the_moment_it_arrives_not_at_its_next_plant_step(params):
    """robot-sim waits for its next plant step listening on the command socket: a command that arrives
    mid-wait is checked, ACKed and in force at once (stamped with its arrival), as a valve driver writes a
    set-point when it gets one; the wait still ends at its deadline."""
    from nmpc_arm.wire.server import RobotServer, ServerConfig

    server = RobotServer(params, ServerConfig(bind="tcp://127.0.0.1:0"))
    ctx = zmq.Context()
    push = ctx.socket(zmq.PUSH)
    push.setsockopt(zmq.LINGER, 0)
    push.connect(server.endpoints[1])
    u = server.safety.setpoint_kpa + 1.0           # within the 2 kPa slew of one command
    sent = {}

    def controller():
        time.sleep(0.05)
        sent["monotonic"] = time.monotonic()
        push.send_multipart(m.encode(m.Header(m.Kind.COMMAND, 1, 0.0, 0.0), u))

    try:
        start = time.monotonic()
        deadline = start + 0.5                      # a plant step far away
        thread = threading.Thread(target=controller)
        thread.start()
        server._serve_until(deadline)
        thread.join()
        ended = time.monotonic()
        assert server.counters["commands_accepted"] == 1 and server.safety.state == "ACTIVE"
        assert np.array_equal(server.safety.setpoint_kpa, u)
        taken = server.epoch_s + server.safety.t_fresh_s   # when the driver took it (monotonic)
        assert sent["monotonic"] <= taken < deadline - 0.2     # long before the step it takes effect at
        assert ended >= deadline
    finally:
        push.close()
        ctx.term()
        server.close()


def test_killing_the_controller_process_makes_the_robot_hold_then_vent(params):
    with robot_sim(["--params", ARM, *FIFO]) as rp:
        observer = connect(params, rp.address)
        ctrl = subprocess.Popen([sys.executable, "-c", _CONTROLLER, ARM, rp.address, "fifo" if ROOT else "normal"],
                                env=os.environ.copy())
        try:
            wait_for(observer, lambda: observer.counters.acks >= 120, timeout_s=30.0)
            assert observer.status["state"] == "ACTIVE"
            p_before = observer.truth().p_kpa
            ctrl.send_signal(signal.SIGKILL)
            ctrl.wait(10)
            kinds = lambda: [e.kind for e in observer.events]  # noqa: E731
            wait_for(observer, lambda: "robot:vent" in kinds(), timeout_s=5.0)
            t_vent = [e.t_s for e in observer.events if e.kind == "robot:vent"][-1]
            wait_for(observer, lambda: observer.truth().t_s > t_vent + 0.3)
            end = observer.truth()
        finally:
            if ctrl.poll() is None:
                ctrl.kill()
                ctrl.wait(10)
            observer.close(vent=False)
    assert ctrl.returncode == -signal.SIGKILL
    last_fresh = max(taken for _, taken in observer.acks.values())   # when the driver took the last command
    for kind, limit in (("robot:hold", 0.050), ("robot:vent", 0.200)):
        ev = [e for e in observer.events if e.kind == kind][-1]
        quiet, since_check = ev.data["quiet_s"], ev.data["since_check_s"]
        assert quiet == pytest.approx(ev.t_s - last_fresh, abs=1e-12)
        # At the watchdog's first check past the stated time: quiet then, still below it at the check before.
        assert quiet >= limit and quiet - since_check < limit
    lo, _ = ArmPneumatics(params).pressure_limits_kpa()
    assert np.array_equal(end.command_kpa, lo)                     # the safe set: vented to p_min
    assert np.all(p_before > 15.0) and np.all(end.p_kpa < 0.5 * p_before)    # and the bladders empty


@pytest.mark.timeout(90)
def test_the_driver_refuses_commands_outside_limits_or_slew_and_latches_after_an_estop(params):
    lo, hi = ArmPneumatics(params).pressure_limits_kpa()
    names = bladder_names(params)
    with robot_sim(["--params", ARM]) as rp:
        robot = connect(params, rp.address)
        ctx = zmq.Context()
        raw = ctx.socket(zmq.PUSH)                     # a controller that skips its own checks
        raw.setsockopt(zmq.LINGER, 0)
        raw.connect(rp.commands)
        try:
            def send(seq, u):
                now = robot.time_s()
                raw.send_multipart(m.encode(m.Header(m.Kind.COMMAND, seq, now, now), np.asarray(u, float)))
                wait_for(robot, lambda: seq in robot.acks or seq in robot.refusals)
                return robot.refusals.get(seq)

            wait_for(robot, lambda: robot.truth().t_s > 0.01)
            u = lo.copy()
            u[0] = hi[0] + 1.0
            reason = send(1, u)
            assert names[0] in reason and f"{hi[0]:.6g}" in reason
            with pytest.raises(PressureLimitError):
                robot.send_command(u)                  # the client checks too
            u = lo.copy()
            u[3] = lo[3] + 2.5                         # slew: 2 kPa per command at most
            assert "slew" in send(2, u) and names[3] in robot.refusals[2]
            u[3] = lo[3] + 2.0
            assert send(3, u) is None
            wait_for(robot, lambda: np.array_equal(robot.truth().command_kpa, u))
            robot.estop()
            wait_for(robot, lambda: robot.status.get("state") == "SAFE")
            wait_for(robot, lambda: np.array_equal(robot.truth().command_kpa, lo))
            assert "latched" in send(4, lo)
            robot.rearm()      # on the client's own socket: the raw socket's next command may overtake it
            wait_for(robot, lambda: any(e.kind == "robot:reset" for e in robot.events))
            assert send(5, lo + 1.0) is None
            wait_for(robot, lambda: np.array_equal(robot.truth().command_kpa, lo + 1.0))
        finally:
            raw.close()
            ctx.term()
            robot.close()
    kinds = [e.kind for e in robot.events if e.kind.startswith("robot:")]
    for k in ("robot:refused", "robot:armed", "robot:estop", "robot:reset"):
        assert k in kinds
    assert robot.counters.refused == 3


# ------------------------------------------------------------------------------------------ the client's checks

class _FakeRobot:
    """A robot in this process: PUB and PULL sockets on free loopback ports and a STATUS announcing them;
    connect() returns a ZmqRobot on it (the STATUS stops once it has connected), close() closes all."""

    def __init__(self, params) -> None:
        import socket as pysocket

        self.ctx = zmq.Context()
        self.pub, self.pull = self.ctx.socket(zmq.PUB), self.ctx.socket(zmq.PULL)
        for s in (self.pub, self.pull):
            s.setsockopt(zmq.LINGER, 0)
        self.port = self.pub.bind_to_random_port("tcp://127.0.0.1")
        cmd_port = self.pull.bind_to_random_port("tcp://127.0.0.1")
        self.epoch = time.monotonic()
        self.params = params
        self.status = {"host": pysocket.gethostname(), "n_joints": params.n_joints, "n_bladders": 10,
                       "bladders": list(bladder_names(params)), "mocap_frames": [], "epoch_monotonic_s": self.epoch,
                       "commands_port": cmd_port, "truth": False}
        self.seq = iter(range(1, 10**6))
        self.robot = None

    def now(self) -> float:
        return time.monotonic() - self.epoch

    def connect(self, **kw) -> ZmqRobot:
        done = threading.Event()

        def announce():
            while not done.is_set():
                self.pub.send_multipart(m.encode(m.Header(m.Kind.STATUS, next(self.seq), self.now(), self.now()),
                                                 self.status))
                time.sleep(0.01)

        thread = threading.Thread(target=announce)
        thread.start()
        try:
            self.robot = ZmqRobot(self.params, f"tcp://127.0.0.1:{self.port}", **kw)
        finally:
            done.set()
            thread.join()
        return self.robot

    def close(self) -> None:
        if self.robot is not None:
            self.robot.close(vent=False)
        self.pub.close()
        self.pull.close()
        self.ctx.term()


def test_the_client_flags_stale_late_dropped_and_sheds_a_backlog(params):
    """A fake robot in this process: a reading published 0.5 s after it was taken, and one older than the
    previous of its kind, are flagged stale (and still delivered, with their sampling times); a seq gap
    counts as dropped; a reading published well before a poll that did not deliver it counts as late; a
    backlog of joint-sensor readings is shed down to the newest 10 ms."""
    fake = _FakeRobot(params)
    robot, pub, seq, now = fake.connect(), fake.pub, fake.seq, fake.now
    try:
        p = np.arange(10.0)

        def publish(stamp_s, sent_s=None, skip=0):
            for _ in range(skip):
                next(seq)
            s = next(seq)
            pub.send_multipart(m.encode_reading(s, PressureReading(stamp_s, p), now() if sent_s is None else sent_s))
            return s

        got = []

        def collect(condition):
            deadline = time.monotonic() + 2.0
            while not condition():
                assert time.monotonic() < deadline, "condition not met in time"
                robot.wait_until(robot.time_s() + 0.005)
                got.extend(robot.poll())

        t = now()
        publish(t)                                   # fresh
        old = publish(t - 0.5)                       # 0.5 s old: stale
        back = publish(t - 0.001)                    # older than the previous pressure: stale
        publish(t + 0.001, skip=3)                   # three seqs never sent: dropped
        c = robot.counters
        collect(lambda: len(got) == 4 and c.stale_readings == 2 and c.dropped == 3)
        t_poll = robot.time_s()
        got.extend(robot.poll())
        late = publish(now(), sent_s=t_poll - 0.010)   # says it left 10 ms before that poll
        collect(lambda: c.late_readings == 1)
        # A backlog of 16 accelerometer readings 2 ms apart in one poll: only those within 10 ms of the
        # newest (6) are delivered, the 10 older ones are shed; all 16 pressures of the same span are kept.
        n_before, received, t1 = len(got), c.received, now()
        for i in range(16):
            pub.send_multipart(m.encode(m.Header(m.Kind.ACCEL, next(seq), t1 + 0.002 * i, now()), np.zeros(2)))
            publish(t1 + 0.002 * i)
        deadline = time.monotonic() + 2.0
        while c.received < received + 32:              # wait_until receives into the queue, poll delivers
            assert time.monotonic() < deadline, "backlog not received in time"
            robot.wait_until(robot.time_s() + 0.005)
        batch = robot.poll()
        got.extend(batch)
    finally:
        fake.close()
    assert [r.t_s for r in got][:4] == [t, t - 0.5, t - 0.001, t + 0.001]
    assert np.array_equal(got[0].p_kpa, p)
    stale = [e for e in robot.events if e.kind == "stale"]
    assert [e.seq for e in stale] == [old, back] and "published 500." in stale[0].detail
    assert [e.kind for e in robot.events if e.kind == "dropped"] == ["dropped"]
    assert [e.seq for e in robot.events if e.kind == "late"] == [late]
    accel = [r for r in batch if not isinstance(r, PressureReading)]
    assert len(accel) == 6 and c.shed_readings == 10 and len(batch) - len(accel) == 16
    assert [round(r.t_s - t1, 6) for r in accel] == [0.02, 0.022, 0.024, 0.026, 0.028, 0.03]
    assert len(got) == n_before + 22


def test_readings_are_offered_to_while_waiting_in_the_wait_and_then_delivered_unshed(params):
    """A fake robot in this process: joint-sensor (ACCEL) and pressure readings queued before a wait are given
    to while_waiting at its start (not pressures alone), none when less than 0.5 ms of the wait is left; the
    next poll delivers every one of them, none shed although they span more than shed_after_s."""
    offered = []
    fake = _FakeRobot(params)
    robot = fake.connect(while_waiting=lambda t, rs: offered.append(list(rs)))
    pub, seq, now = fake.pub, fake.seq, fake.now
    try:
        robot.poll()

        def queue(*kinds):
            t = now()
            for i, kind in enumerate(kinds):
                stamp = t - 0.03 + 0.01 * i
                if kind == "p":
                    pub.send_multipart(m.encode_reading(next(seq), PressureReading(stamp, np.zeros(10)), now()))
                else:
                    pub.send_multipart(m.encode(m.Header(m.Kind.ACCEL, next(seq), stamp, now()), np.zeros(2)))
            deadline = time.monotonic() + 2.0
            want = robot.counters.received + len(kinds)
            while robot.counters.received < want:
                assert time.monotonic() < deadline, "readings not received in time"
                robot._sub.poll(5)
                robot._drain()

        queue("p", "p")
        robot.wait_until(robot.time_s() + 0.2)
        assert offered == []                                     # pressures alone: left for the tick
        queue("a", "p", "a")
        robot.wait_until(robot.time_s() + 0.2)
        assert [[type(r).__name__ for r in rs] for rs in offered] == [
            ["PressureReading", "PressureReading", "AccelReading", "PressureReading", "AccelReading"]]
        batch = robot.poll()
        assert len(batch) == 5 and robot.counters.shed_readings == 0     # the accels span 20 ms: not shed
        queue("a")
        robot.wait_until(robot.time_s() + 0.0002)                # less than fuse_before_s left: not offered
        assert len(offered) == 1 and len(robot.poll()) == 1
    finally:
        fake.close()


# ------------------------------------------------------------------------------------------ the command

@pytest.mark.timeout(120)
def test_realtime_command_runs_a_controller_against_a_robot_process(tmp_path):
    out = tmp_path / "rt.json"
    done = subprocess.run([sys.executable, "-m", "nmpc_arm.cli", "realtime", "--controller", "four-state",
                           "--duration", "1", "--segment", "0.5", "--oracle", "--json", str(out)],
                          capture_output=True, text=True, timeout=110, env=os.environ.copy())
    assert done.returncode == 0, done.stderr[-2000:]
    assert "deadline misses" in done.stdout and "simulated time" in done.stdout
    run = json.loads(out.read_text())["runs"][0]
    acc, ticks = run["accounting"], run["timing"]["ticks"]
    assert acc["complete"] and acc["acked"] + acc["refused"] == acc["commands_sent"] == ticks
    assert run["simulated"]["ticks"] == 300
    if run["aborted"] is None:
        assert ticks == 300 and acc["acked"] == 300 and math.isfinite(run["wall_clock"]["rms_error_deg"])
    else:   # on a machine loaded enough to stall the client for 200 ms, the robot's watchdog vents
        assert "robot state" in run["aborted"] and run["robot"]["state"] == "SAFE"


def test_control_figures_of_a_known_response_and_a_one_tick_segment():
    """Figures of a synthetic log: an exponential approach to each goal (time constant 0.1 s: 2 % settling
    at 0.1·ln 50 = 0.391 s), and a run so late that its first goal held for one tick only."""
    from nmpc_arm.experiments.realtime import control_figures

    t = np.arange(600) / 300.0
    goal = np.where(t[:, None] < 1.0, 0.5, 0.2) * np.ones((1, 2))
    q = np.zeros((600, 3))
    for k in range(1, 600):
        q[k, 1:] = goal[k] + (q[k - 1, 1:] - goal[k]) * math.exp(-(t[k] - t[k - 1]) / 0.1)
    log = {"actuated_indices": np.array([1, 2]), "t_s": t, "goal_rad": goal, "q_true_rad": q,
           "fallback_used": np.zeros(600, dtype=bool)}
    f = control_figures(log)
    assert f["settling_time_s"] == pytest.approx(0.1 * math.log(50.0), abs=2.0 / 300.0)
    assert f["unsettled_steps"] == 0 and f["ticks"] == 600
    assert f["rms_error_deg"] == pytest.approx(math.degrees(math.sqrt(np.mean((q[:, 1:] - goal) ** 2))))
    late = dict(log, goal_rad=np.vstack([goal[:1] * 0.0 + 0.7, goal[1:]]))   # segment 0 is one tick
    assert math.isfinite(control_figures(late)["settling_time_s"])
