"""The hardware boundary: what the closed loop (nmpc_arm.runner) needs from a robot, real or simulated.

A ``Robot`` is the arm it is (``params``), one clock (``time_s``), pressure commands out
(``send_command``), sensor records in (``poll``, records of nmpc_arm.signals) and a way to let time
pass (``wait_until``: real time on hardware, simulated time in the simulator). Nothing else: the runner
drives every robot through these five names, so a hardware driver (e.g. ROS: pressure topics at
~1 kHz, mocap quaternions at ~300 Hz, pressure commands out) replaces the simulator without touching
the runner. docs/hardware.md explains how to write one.

Simulator-only hooks are separate protocols a driver normally does not implement:
  - ``SupportsTruth.truth() -> TrueState``: the plant's true state, for logging (and the oracle);
  - ``SupportsPayload.set_payload(mass_kg)``: a real robot's payload is physical (it is handed to the
    gripper), so payload events only run on robots that have this hook;
  - ``SupportsReadingsLog.readings_log()``: every reading produced with its delivery time, in flight
    ones included (a driver that stamps arrival times may offer it too).

``SimulatedRobot`` is the simulator behind the protocol: Plant (nmpc_arm.plant) + Sensors
(nmpc_arm.sensors, with their rates, latency and dropouts).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from .errors import ParameterError, PressureLimitError, check_vector
from .params import ArmParams
from .plant import PlantConfig, make_plant
from .pneumatics import ArmPneumatics
from .sensors import SensorConfig, Sensors, default_sensor_config
from .signals import Reading

# A command entry may exceed [p_min, p_max] by this much (rounding) before it is rejected [kPa]
# (the same tolerance the plant counts limit violations with).
COMMAND_TOL_KPA = 1e-9


@runtime_checkable
class Robot(Protocol):
    """A pneumatic soft arm the runner can close the loop on.

    params: the ArmParams of the arm (joint names, limits, n, na). Times are seconds on ONE clock,
    the one that stamps the readings. Pressures in kPa, (2·na,), interleaved P0, P1 per actuated joint.
    """

    params: ArmParams

    def time_s(self) -> float:
        """Now on the robot's clock [s] (monotonic; the clock of every reading's t_s)."""
        ...

    def send_command(self, u_kpa: np.ndarray) -> None:
        """Command bladder pressures u_kpa (2·na,) [kPa], held until the next command.

        Validates: ShapeError / NonFiniteError for a wrong shape or NaN/inf, PressureLimitError
        (joint, value, limit) for an entry outside [p_min_kpa, p_max_kpa] (check_command)."""
        ...

    def poll(self) -> list[Reading]:
        """The readings delivered since the last poll, in order of delivery (possibly none)."""
        ...

    def wait_until(self, t_s: float) -> None:
        """Return at time t_s [s] on the robot's clock (at once if it has passed). Hardware: sleep
        in real time; simulator: advance the simulation to the first plant step at or after t_s."""
        ...


@dataclass(frozen=True)
class TrueState:
    """The simulator's true state at t_s [s]: q_rad (n,), v_rad_s (n,), p_kpa (2·na,) [rad, rad/s,
    kPa]; command_kpa (2·na,) the command in force; payload_kg [kg]; limit_violations: command entries
    received outside [p_min, p_max] so far; ee_m (3,): the true end effector's world position [m] where
    the plant knows more than the joint angles do (the hardware profile: base sway, link bending, DH
    errors), else None (then it is the forward kinematics of q_rad)."""

    t_s: float
    q_rad: np.ndarray
    v_rad_s: np.ndarray
    p_kpa: np.ndarray
    command_kpa: np.ndarray
    payload_kg: float
    limit_violations: int
    ee_m: np.ndarray | None = None


@runtime_checkable
class SupportsTruth(Protocol):
    """A robot that knows its true state (the simulator; no hardware driver has it)."""

    def truth(self) -> TrueState: ...


@runtime_checkable
class SupportsPayload(Protocol):
    """A robot whose payload is set by software (the simulator). On hardware the load is physical."""

    def set_payload(self, mass_kg: float) -> None: ...


@runtime_checkable
class SupportsReadingsLog(Protocol):
    """A robot that keeps [(delivery time [s], reading), ...] of every reading it produced."""

    def readings_log(self) -> list[tuple[float, Reading]]: ...


def bladder_names(params: ArmParams) -> tuple[str, ...]:
    """Names of the 2·na command entries: '<joint> P0', '<joint> P1' per actuated joint."""
    return tuple(f"{params.joints[i].name} P{b}" for i in params.actuated_indices for b in (0, 1))


def check_command(params: ArmParams, u_kpa, name: str = "u_kpa") -> np.ndarray:
    """u_kpa as a float copy (2·na,) [kPa], validated for a robot of params.

    ShapeError / NonFiniteError for a wrong shape or NaN/inf; PressureLimitError naming the joint and
    bladder, the value and the limit it breaks for an entry outside [p_min_kpa, p_max_kpa]
    (COMMAND_TOL_KPA of rounding allowed). CommandCheck(params) is the same check with the limits
    computed once, for a loop that checks every tick."""
    return CommandCheck(params)(u_kpa, name)


class CommandCheck:
    """check_command for one arm, its limits (2·na,) [kPa] computed once: check(u_kpa, name) → the
    float copy, or the same errors."""

    def __init__(self, params: ArmParams) -> None:
        self.params, self.size = params, 2 * params.n_actuated
        self.p_min_kpa, self.p_max_kpa = ArmPneumatics(params).pressure_limits_kpa()
        self._lo, self._hi = self.p_min_kpa - COMMAND_TOL_KPA, self.p_max_kpa + COMMAND_TOL_KPA

    def __call__(self, u_kpa, name: str = "u_kpa") -> np.ndarray:
        u = check_vector(name, u_kpa, self.size)
        if ((u < self._lo) | (u > self._hi)).any():
            b = int(np.flatnonzero((u < self._lo) | (u > self._hi))[0])
            limit = self.p_min_kpa[b] if u[b] < self.p_min_kpa[b] else self.p_max_kpa[b]
            raise PressureLimitError(bladder_names(self.params)[b], float(u[b]), float(limit))
        return u


class SimulatedRobot:
    """The simulator as a Robot: Plant (true params, plant_config) + Sensors (sensor_config).

    params: the TRUE arm; plant_config: PlantConfig (None: default); sensor_config: SensorConfig
    (None: default_sensor_config(params)); seed: all randomness (plant disturbance, sensor noise,
    dropouts) derives from it; x0 (nx,): initial state (default at rest, q = 0, p = 0).
    The sensors sample once at construction (t = 0), then after every plant step; a reading is
    delivered (returned by poll) at its sampling time + its sensor's latency.
    Simulator-only: truth(), set_payload(), readings_log(), dt_plant_s, seed.
    """

    def __init__(
        self,
        params: ArmParams,
        plant_config: PlantConfig | None = None,
        sensor_config: SensorConfig | None = None,
        seed: int = 0,
        *,
        x0: np.ndarray | None = None,
    ) -> None:
        self.params = params
        self._check = CommandCheck(params)
        self.seed = int(seed)
        seq_plant, seq_sensors = np.random.SeedSequence(self.seed).spawn(2)
        self._plant = make_plant(params, plant_config, x0=x0, seed=seq_plant)
        self.dt_plant_s = self._plant.config.dt_s
        self._eps = 1e-9 * self.dt_plant_s
        config = sensor_config if sensor_config is not None else default_sensor_config(params)
        self._sensors = Sensors(params, config, self.dt_plant_s, seed=seq_sensors)
        self._inbox: list[tuple[float, int, Reading]] = []  # (delivery time, order, reading)
        self._produced: list[tuple[float, Reading]] = []
        self._collect()

    def _collect(self) -> None:
        for t_del, reading in self._sensors.sample(self._plant):
            self._inbox.append((t_del, len(self._produced), reading))
            self._produced.append((t_del, reading))

    # ------------------------------------------------------------------ Robot
    def time_s(self) -> float:
        """Simulated time [s] (plant steps × dt)."""
        return self._plant.t_s

    def send_command(self, u_kpa: np.ndarray) -> None:
        """check_command, then the plant's pressure loops follow u_kpa (2·na,) [kPa]."""
        self._plant.set_command(self._check(u_kpa))

    def poll(self) -> list[Reading]:
        """Readings delivered by now (delivery time <= time_s()) not returned before."""
        t = self._plant.t_s + self._eps
        self._inbox.sort(key=lambda r: (r[0], r[1]))
        n_due = 0
        while n_due < len(self._inbox) and self._inbox[n_due][0] <= t:
            n_due += 1
        due = [r[2] for r in self._inbox[:n_due]]
        del self._inbox[:n_due]
        return due

    def wait_until(self, t_s: float) -> None:
        """Step the plant (sampling the sensors after each step) to the first step at or after t_s [s]."""
        t = float(t_s)
        if not math.isfinite(t):
            raise ParameterError("t_s", t_s, "finite", "SimulatedRobot.wait_until")
        while self._plant.t_s + self._eps < t:
            self._plant.step()
            self._collect()

    # ------------------------------------------------------------------ simulator only
    def truth(self) -> TrueState:
        """The plant's true state now (for logging; a hardware driver has no such method)."""
        p = self._plant
        ee = getattr(p, "ee_position_m", None)
        return TrueState(p.t_s, p.q, p.v, p.p, p.command_kpa, p.payload_kg, p.limit_violations,
                         None if ee is None else ee())

    def set_payload(self, mass_kg: float) -> None:
        """The gripper holds a point mass mass_kg [kg] from now on (0 releases it)."""
        self._plant.set_payload(mass_kg)

    def readings_log(self) -> list[tuple[float, Reading]]:
        """[(delivery time [s], reading), ...] of every reading sampled so far, in sampling order."""
        return list(self._produced)

    @property
    def mocap_frames(self) -> tuple[str, ...]:
        """Frames the simulated motion capture tracks (empty when it is off)."""
        return self._sensors.mocap_frames


__all__ = [
    "COMMAND_TOL_KPA",
    "CommandCheck",
    "Robot",
    "SimulatedRobot",
    "SupportsPayload",
    "SupportsReadingsLog",
    "SupportsTruth",
    "TrueState",
    "bladder_names",
    "check_command",
]
