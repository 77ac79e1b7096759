"""The safety supervisor at the robot boundary (as ros2_control's limiters and Franka's reflexes).

Once per controller tick, before the controller steps, the runner (nmpc_arm.runner) hands the
supervisor the estimate (None when the estimator raised SensorError), the command in force and the
age of the estimator's data. The supervisor decides one of three modes:

* ``ok``: the controller steps and its command is sent (the supervisor never intervenes in a healthy
  run);
* ``hold``: on a fault, the controller is not stepped; the last safe command — the last one issued on
  an estimate not flagged degraded (a fault is usually detected some ticks after the data went bad, and
  the commands of those ticks were computed from it) — is returned to at the slew limit and held. If the
  fault clears and stays clear for ``recover_after_s``, the mode is ok again and the controller is reset
  on the estimate and the command in force before it steps;
* ``vent``: when the fault is still present ``vent_after_s`` after the hold began, every bladder is
  driven to ``vent_kpa`` (both bladders of a joint equal: no net bladder torque; the arm relaxes onto
  its fabric stiffness and the pressures to near atmosphere). The command moves along a straight line
  from the held command to that set over ``vent_ramp_s``, so each joint's bladder torque unwinds
  gradually and the arm settles quasi-statically (dropping the high bladder first at the slew limit
  whips the arm under gravity: the shoulder swung 20° past its limit in the simulator), and never faster
  than the slew limit, within [p_min, p_max] (control.base.CommandLimits). Latched for the rest of the
  run: a safe stop.

Faults, in the priority order their reason codes are reported (REASONS):

* ``sensor_error``: the estimator raised SensorError (no estimate);
* ``stale``: the estimator's oldest per-joint / per-channel valid sample is older than
  ``stale_after_s`` (estimation.base.SupportsHealth.data_age_s; for an estimator without it: the time
  since the last estimate not flagged degraded);
* ``degraded``: every estimate for longer than ``degraded_after_s`` was flagged degraded;
* ``pressure_mismatch``: a measured pressure differs from what its command predicts by more than
  ``mismatch_kpa`` for longer than ``mismatch_after_s`` — a stuck, frozen, disconnected or mis-scaled
  sensor, a stuck valve, or a burst bladder. The prediction is the robot's own actuator driven by the
  command in force. For an arm with a hardware table (params.hardware: the 'hardware' profile) it is the
  valve model actuator.reference.HardwarePressureModel (ISO 6358 flow through the spool its PID opens,
  the compressible bladder pumped by the estimate's joint motion, the actuation and tube delays): the
  physical valve saturates (the arm's 117 kPa step fills at ≈ 70 kPa/s) and the first-order model would
  call every large step a mismatch. Otherwise it is the first-order model dP/dt = −αP + βPd of the
  robot's own joint parameters (pneumatics.pressure_rate, exact over each tick), what the ideal plant's
  loop does. Either way the healthy loop's lag (a 600 kPa/s slew leads the pressure by ≈ slew/α =
  40 kPa) is not a mismatch;
* ``joint_limit``: an estimated joint angle beyond its limit [q_min, q_max] by more than
  ``joint_limit_tol_rad``.

Every change of mode is recorded in ``transitions`` ((t_s, mode, reason), ...); the runner logs the
mode and reason of every tick (runlog: supervisor_mode, supervisor_reason).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .control.base import CommandLimits
from .errors import ParameterError, check_vector
from .params import ArmParams
from .signals import StateEstimate

MODES = ("ok", "hold", "vent")
REASONS = ("sensor_error", "stale", "degraded", "pressure_mismatch", "joint_limit")


@dataclass(frozen=True)
class SupervisorSettings:
    """Limits of the safety supervisor (module docstring); times [s], pressures [kPa], angles [rad].

    stale_after_s = 0.1: data age beyond which the estimate is stale (the estimators flag degraded at
      0.02 s and raise SensorError at 0.2 s; 0.1 s is 30 mocap samples: 50 % per-frame dropout never
      leaves a joint unmeasured that long).
    degraded_after_s = 0.5: continuous degraded flags tolerated (a partial mocap sample flags the tick).
    mismatch_kpa = 30, mismatch_after_s = 0.25: pressure vs the prediction of its command (module
      docstring). Healthy model error: the ideal plant's valve saturation stays below 20 kPa against the
      first-order model; on the hardware profile the valve model stays within 7 kPa of the estimate
      (≤ 6.5 kPa measured in 3 s runs of both robots, four-state and RTI, goals across the workspace, a
      payload change; per-trial gains, drift, spool lag, PID integral and estimation error are not in
      it), where the first-order model was 60–83 kPa off; the sensor noise is 0.3 kPa.
    joint_limit_tol_rad = 5°: tolerated excursion beyond a joint limit (overshoot at a goal on the limit).
    vent_after_s = 0.5: hold time before venting while the fault persists.
    vent_ramp_s = 2.0: duration of the straight-line move from the held command to the vent set (0: at
      the slew limit).
    recover_after_s = 0.1: fault-free time in hold before control resumes.
    vent_kpa = 5: the safe pressure of every bladder (clipped to each joint's [p_min, p_max]).
    """

    stale_after_s: float = 0.1
    degraded_after_s: float = 0.5
    mismatch_kpa: float = 30.0
    mismatch_after_s: float = 0.25
    joint_limit_tol_rad: float = math.radians(5.0)
    vent_after_s: float = 0.5
    vent_ramp_s: float = 2.0
    recover_after_s: float = 0.1
    vent_kpa: float = 5.0

    def __post_init__(self) -> None:
        for name in ("stale_after_s", "degraded_after_s", "mismatch_kpa", "mismatch_after_s",
                     "joint_limit_tol_rad", "vent_after_s", "vent_ramp_s", "recover_after_s", "vent_kpa"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0.0:
                raise ParameterError(name, v, ">= 0 and finite", "SupervisorSettings")
            object.__setattr__(self, name, float(v))


@dataclass(frozen=True)
class SupervisorDecision:
    """One tick's decision: mode (MODES); reason ('' in ok, else the REASONS code of the fault that left
    ok, or that was present when venting began); u_kpa (2·na,) the command to send instead of the
    controller's (None in ok); resume: True on the first ok tick after a hold (reset the controller)."""

    mode: str
    reason: str = ""
    u_kpa: np.ndarray | None = None
    resume: bool = False


class Supervisor:
    """The state machine of the module docstring for one run on an arm of params.

    params: the robot's arm (limits, pressure model); settings: SupervisorSettings (None: defaults);
    dt_s: the controller period [s] (the vent command's slew per tick). Call reset at the start, then per
    tick check(), and commanded() with every command sent.
    """

    def __init__(self, params: ArmParams, settings: SupervisorSettings | None = None, dt_s: float = 1.0 / 300.0):
        self.params = params
        self.settings = settings if settings is not None else SupervisorSettings()
        if not isinstance(self.settings, SupervisorSettings):
            raise ParameterError("settings", settings, "a SupervisorSettings", "Supervisor")
        if not (isinstance(dt_s, (int, float)) and math.isfinite(dt_s) and dt_s > 0.0):
            raise ParameterError("dt_s", dt_s, "> 0 and finite [s]", "Supervisor")
        self.dt_s = float(dt_s)
        self.limits = CommandLimits.of(params, self.dt_s)
        joints = params.actuated_joints()
        self._alpha = np.repeat([j.alpha_per_s for j in joints], 2)
        self._beta = np.repeat([j.beta_per_s for j in joints], 2)
        self._decaying = self._alpha > 0.0                             # the exact step's two forms, per channel
        self._alpha_or_1 = np.where(self._decaying, self._alpha, 1.0)
        self._q_lo, self._q_hi = params.q_limits_rad
        self._hardware_model = None
        if params.hardware is not None:
            # imported here, as plant.make_plant imports the hardware plant: an ideal arm never loads it
            from .actuator.reference import HardwarePressureModel

            self._hardware_model = HardwarePressureModel(params)
        self._vent = np.clip(np.full(self.limits.p_min_kpa.shape, self.settings.vent_kpa),
                             self.limits.p_min_kpa, self.limits.p_max_kpa)
        self.reset(0.0, np.zeros(self._alpha.size), np.zeros(self._alpha.size))

    def reset(self, t_s: float, p_kpa: np.ndarray, u_kpa: np.ndarray) -> None:
        """Start at t_s [s] in ok with pressures p_kpa (2·na,) and the command in force u_kpa (2·na,) [kPa]."""
        nb = self._alpha.size
        self.mode, self.reason = "ok", ""
        self.transitions: list[tuple[float, str, str]] = []
        self._t = float(t_s)
        self._p_model = check_vector("p_kpa", p_kpa, nb)
        self._u_last = check_vector("u_kpa", u_kpa, nb)
        if self._hardware_model is not None:
            self._hardware_model.reset(t_s, self._p_model, self._u_last)
        self._u_safe = self._u_last.copy()          # last command issued on a healthy estimate
        self._healthy = False                      # this tick: ok, an estimate, not degraded
        self._t_good = float(t_s)                  # last estimate not degraded
        self._mismatch_since = np.full(nb, np.nan)  # per channel: start of the current mismatch
        self._t_hold = self._t_clear = math.nan
        self._vent_from, self._vent_ticks = self._u_last.copy(), 0

    # ------------------------------------------------------------------ per tick
    def check(self, t_s: float, estimate: StateEstimate | None, u_in_force_kpa: np.ndarray, *,
              data_age_s: float | None = None) -> SupervisorDecision:
        """The decision for the tick at t_s [s]: estimate (None: the estimator raised SensorError), the
        command in force u_in_force_kpa (2·na,) [kPa] since the previous tick, data_age_s [s] the
        estimator's data age (None: derived from the degraded flags)."""
        t = float(t_s)
        self._advance_model(t, np.asarray(u_in_force_kpa, dtype=float), estimate)
        faults = self._faults(t, estimate, data_age_s)
        self._healthy = self.mode == "ok" and not faults and estimate is not None and not estimate.degraded
        s = self.settings
        if self.mode == "vent":
            return self._vent_step()
        if self.mode == "ok":
            if not faults:
                return SupervisorDecision("ok")
            self._enter("hold", faults[0], t)
            self._t_hold, self._t_clear = t, math.nan
        if faults:
            self._t_clear = math.nan
            if t - self._t_hold >= s.vent_after_s:
                self._enter("vent", faults[0], t)
                self._vent_from = self._u_last.copy()
                return self._vent_step()
        else:
            if math.isnan(self._t_clear):
                self._t_clear = t
            if t - self._t_clear >= s.recover_after_s:
                self._enter("ok", "", t)
                return SupervisorDecision("ok", resume=True)
        u, _ = self.limits.enforce(self._u_safe, self._u_last)
        return SupervisorDecision("hold", self.reason, u)

    def commanded(self, u_kpa: np.ndarray) -> None:
        """Record the command just issued (2·na,) [kPa] (on a healthy tick it becomes the last safe one)."""
        self._u_last = np.array(u_kpa, dtype=float).reshape(-1)
        if self._healthy:
            self._u_safe = self._u_last.copy()

    @property
    def predicted_pressures_kpa(self) -> np.ndarray:
        """(2·na,) the pressures the first-order model predicts from the commands in force [kPa]."""
        return self._p_model.copy()

    # ------------------------------------------------------------------ internals
    def _enter(self, mode: str, reason: str, t: float) -> None:
        self.mode, self.reason = mode, reason
        self.transitions.append((t, mode, reason))

    def _vent_step(self) -> SupervisorDecision:
        """The n-th vent tick: u_from + (vent − u_from)·min(1, n·dt/vent_ramp_s), slew- and range-limited."""
        self._vent_ticks += 1
        ramp = self.settings.vent_ramp_s
        frac = 1.0 if ramp <= 0.0 else min(1.0, self._vent_ticks * self.dt_s / ramp)
        target = self._vent_from + (self._vent - self._vent_from) * frac
        u, _ = self.limits.enforce(target, self._u_last)
        return SupervisorDecision("vent", self.reason, u)

    def _advance_model(self, t: float, u: np.ndarray, est: StateEstimate | None = None) -> None:
        """Step the reference pressures from the previous tick to t under the held command u: on an arm
        with a hardware table, the valve model (actuator.reference) moved by the estimate's joint state;
        else the exact step of dP/dt = −αP + βu."""
        dt = t - self._t
        if self._hardware_model is not None:
            u = np.where(np.isfinite(u), u, self._u_last)
            q, v = (None, None) if est is None else (est.q_rad, est.v_rad_s)
            self._p_model = self._hardware_model.advance(t, u, q, v).copy()
        elif dt > 0.0:
            a = self._alpha
            finite = np.isfinite(u)
            if not finite.all():
                u = np.where(finite, u, self._u_last)
            decay = np.exp(-a * dt)
            gain = np.where(self._decaying, self._beta * (1.0 - decay) / self._alpha_or_1, self._beta * dt)
            self._p_model = decay * self._p_model + gain * u
        self._t = max(self._t, t)

    def _faults(self, t: float, est: StateEstimate | None, data_age_s: float | None) -> list[str]:
        s, out = self.settings, []
        if est is None:
            self._mismatch_since[:] = np.nan
            return ["sensor_error"]
        if not est.degraded:
            self._t_good = t
        age = data_age_s if data_age_s is not None else t - self._t_good
        if not age <= s.stale_after_s:   # NaN counts as stale
            out.append("stale")
        if t - self._t_good > s.degraded_after_s:
            out.append("degraded")
        off = np.abs(np.asarray(est.p_kpa, dtype=float) - self._p_model) > s.mismatch_kpa
        self._mismatch_since = np.where(off, np.where(np.isnan(self._mismatch_since), t, self._mismatch_since),
                                        np.nan)
        if np.any(t - self._mismatch_since[off] > s.mismatch_after_s):
            out.append("pressure_mismatch")
        q = np.asarray(est.q_rad, dtype=float)
        tol = s.joint_limit_tol_rad
        if np.any((q < self._q_lo - tol) | (q > self._q_hi + tol)):
            out.append("joint_limit")
        return out


__all__ = ["MODES", "REASONS", "Supervisor", "SupervisorDecision", "SupervisorSettings"]
