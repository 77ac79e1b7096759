"""Driver-side safety of a valve driver: what the robot does on its own, whatever the controller sends.

``DriverSafety`` is a state machine fed with the driver's clock; it owns the pressure set-point the
valves follow (``setpoint_kpa``) and logs every event:

  IDLE    no command since start or RESET: the set-point is the initial one (the arm at rest)
  ACTIVE  a fresh, valid command within hold_after_s
  HOLD    no fresh valid command for hold_after_s (default 50 ms): the last set-point is held; a valid
          command resumes (ACTIVE)
  SAFE    no fresh valid command for vent_after_s (default 200 ms), an emergency stop, or a VENT request:
          the set-point jumps to the safe pressure set (default every bladder at p_min: vented to
          atmosphere) and stays there, latched; every command is refused until RESET (then IDLE)

Every command is re-checked as the controller should have checked it: shape, finite values, each entry
within [p_min, p_max] (robot.check_command, COMMAND_TOL_KPA of rounding), and the slew limit, |u − the
set-point in force| ≤ slew_kpa_per_s · command_period_s per bladder (the controllers' CommandLimits allow
slew·dt per control step, so a controller at a rate ≥ 1/command_period_s passes). A refused command
changes nothing; it is logged with its reason, and it does not feed the watchdog.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import NmpcArmError, ParameterError
from ..params import ArmParams
from ..pneumatics import ArmPneumatics
from ..robot import CommandCheck, bladder_names, check_command

STATES = ("IDLE", "ACTIVE", "HOLD", "SAFE")


@dataclass(frozen=True)
class SafetyConfig:
    """hold_after_s, vent_after_s [s]: watchdog times without a fresh valid command (0 < hold < vent);
    command_period_s [s]: the slowest controller period the slew check allows for; safe_kpa: the safe
    pressure set [kPa], one value for every bladder or (2·na,) values, None = each bladder's p_min."""

    hold_after_s: float = 0.050
    vent_after_s: float = 0.200
    command_period_s: float = 1.0 / 300.0
    safe_kpa: float | tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        where = "SafetyConfig"
        if not (math.isfinite(self.hold_after_s) and self.hold_after_s > 0.0):
            raise ParameterError("hold_after_s", self.hold_after_s, "finite and > 0 s", where)
        if not (math.isfinite(self.vent_after_s) and self.vent_after_s > self.hold_after_s):
            raise ParameterError("vent_after_s", self.vent_after_s, f"finite and > hold_after_s = {self.hold_after_s}",
                                 where)
        if not (math.isfinite(self.command_period_s) and self.command_period_s > 0.0):
            raise ParameterError("command_period_s", self.command_period_s, "finite and > 0 s", where)
        if self.safe_kpa is not None and not isinstance(self.safe_kpa, (int, float)):
            object.__setattr__(self, "safe_kpa", tuple(float(v) for v in self.safe_kpa))

    def safe_set(self, params: ArmParams) -> np.ndarray:
        """The safe pressure set (2·na,) [kPa], checked against the limits (PressureLimitError)."""
        lo, _ = ArmPneumatics(params).pressure_limits_kpa()
        if self.safe_kpa is None:
            return lo.copy()
        value = np.full(lo.shape, float(self.safe_kpa)) if isinstance(self.safe_kpa, (int, float)) else self.safe_kpa
        return check_command(params, value, "safe_kpa")


@dataclass(frozen=True)
class SafetyEvent:
    """t_s [s] on the driver's clock; kind: 'armed', 'refused', 'hold', 'resume', 'vent', 'estop',
    'reset'; detail: text (the reason of a refusal names the bladder, the value and the limit);
    quiet_s [s]: a watchdog event's time since the last fresh command; since_check_s [s]: since the
    watchdog's previous check (so quiet_s − since_check_s was still below the limit: it acted at its first
    check past it). NaN for other events."""

    t_s: float
    kind: str
    detail: str = ""
    quiet_s: float = math.nan
    since_check_s: float = math.nan


class DriverSafety:
    """The safety state machine of one arm (see the module docstring). params: the arm (limits, slew,
    bladder names); setpoint_kpa (2·na,): the set-point in force at t_s [s] (the arm at rest)."""

    def __init__(self, params: ArmParams, config: SafetyConfig, setpoint_kpa: np.ndarray, t_s: float) -> None:
        self.params, self.config = params, config
        self.safe_kpa = config.safe_set(params)
        self.max_step_kpa = ArmPneumatics(params).slew_kpa_per_s() * config.command_period_s
        self._check = CommandCheck(params)
        self.setpoint_kpa = self._check(setpoint_kpa, "initial set-point")
        self.state = "IDLE"
        self.t_fresh_s = float(t_s)     # last valid command (or start / reset)
        self._t_check_s = float(t_s)    # the watchdog's previous check
        self.events: list[SafetyEvent] = []
        self._names = bladder_names(params)

    def _event(self, t_s: float, kind: str, detail: str = "", **timing: float) -> SafetyEvent:
        ev = SafetyEvent(float(t_s), kind, detail, **timing)
        self.events.append(ev)
        return ev

    def command(self, t_s: float, u_kpa) -> tuple[bool, str]:
        """A command arriving at t_s [s]: (True, '') and the set-point becomes u_kpa, or (False, reason)
        and nothing changes."""
        if self.state == "SAFE":
            reason = "latched in the safe state: send RESET first"
            self._event(t_s, "refused", reason)
            return False, reason
        try:
            u = self._check(u_kpa, "command")
        except NmpcArmError as exc:
            reason = str(exc)
            self._event(t_s, "refused", reason)
            return False, reason
        step = np.abs(u - self.setpoint_kpa)
        bad = np.flatnonzero(step > self.max_step_kpa * (1.0 + 1e-9) + 1e-9)
        if bad.size:
            b = int(bad[0])
            reason = (f"slew: bladder '{self._names[b]}' changed by {step[b]:.6g} kPa in one command, limit "
                      f"{self.max_step_kpa[b]:.6g} kPa (slew × {self.config.command_period_s:.6g} s)")
            self._event(t_s, "refused", reason)
            return False, reason
        if self.state == "IDLE":
            self._event(t_s, "armed", "first valid command")
        elif self.state == "HOLD":
            self._event(t_s, "resume", f"fresh command after {t_s - self.t_fresh_s:.4f} s")
        self.state, self.setpoint_kpa, self.t_fresh_s = "ACTIVE", u, float(t_s)
        return True, ""

    def update(self, t_s: float) -> None:
        """The watchdog at t_s [s]: HOLD after hold_after_s, SAFE after vent_after_s without a fresh command."""
        quiet, timing = t_s - self.t_fresh_s, {"quiet_s": t_s - self.t_fresh_s, "since_check_s": t_s - self._t_check_s}
        self._t_check_s = float(t_s)
        if self.state == "ACTIVE" and quiet >= self.config.hold_after_s:
            self.state = "HOLD"
            self._event(t_s, "hold", f"no fresh command for {quiet:.4f} s (hold after {self.config.hold_after_s} s)",
                        **timing)
        if self.state == "HOLD" and quiet >= self.config.vent_after_s:
            self._vent(t_s, "vent", f"no fresh command for {quiet:.4f} s (vent after {self.config.vent_after_s} s)",
                       **timing)

    def _vent(self, t_s: float, kind: str, detail: str, **timing: float) -> None:
        self.state, self.setpoint_kpa = "SAFE", self.safe_kpa.copy()
        self._event(t_s, kind, detail + f"; set-point = safe set {np.round(self.safe_kpa, 3).tolist()} kPa", **timing)

    def estop(self, t_s: float) -> None:
        """Emergency stop: the safe set at once, latched until reset."""
        self._vent(t_s, "estop", "emergency stop")

    def vent(self, t_s: float, reason: str = "vent requested") -> None:
        """Go to the safe set at once (e.g. the controller closing), latched until reset."""
        self._vent(t_s, "vent", reason)

    def reset(self, t_s: float) -> None:
        """Re-arm after SAFE (or restart the watchdog): IDLE at the set-point in force, the next valid
        command (slew-checked against it) arms the driver."""
        self.state, self.t_fresh_s = "IDLE", float(t_s)
        self._event(t_s, "reset", f"set-point {np.round(self.setpoint_kpa, 3).tolist()} kPa")


__all__ = ["STATES", "DriverSafety", "SafetyConfig", "SafetyEvent"]
