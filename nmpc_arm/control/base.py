"""The one Controller protocol, the optional AcceptsDisturbance capability, and the limit guarantee
every controller applies last."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from ..errors import GoalOutOfLimitsError, InfeasibleSettingsError, NonFiniteError, ShapeError, real_array
from ..params import ArmParams
from ..pneumatics import ArmPneumatics
from ..signals import ControlStep, StateEstimate


@runtime_checkable
class Controller(Protocol):
    """A controller for an arm with na actuated joints, run every dt_s seconds.

    goal_rad (na,): goal angles of the actuated joints (ArmParams.actuated_indices order).
    """

    name: str
    dt_s: float

    def reset(self, estimate: StateEstimate, u_prev_kpa: np.ndarray | None = None) -> None:
        """Forget plans and warm starts; u_prev_kpa (2·na,) is the command in force (for the slew limit)."""
        ...

    def step(self, t_s: float, estimate: StateEstimate, goal_rad: np.ndarray) -> ControlStep:
        """One control step at time t_s [s]."""
        ...


@runtime_checkable
class AcceptsDisturbance(Protocol):
    """A controller whose model takes a known external joint torque (an optional capability of a
    Controller; control/disturbance.OffsetFree feeds it a disturbance observer's estimate)."""

    def set_disturbance(self, tau_nm: np.ndarray) -> None:
        """Known external joint torques tau_nm (n,) [N·m] in the model from the next step on (zero by
        default, kept across reset)."""
        ...


@dataclass(frozen=True)
class CommandLimits:
    """Pressure-command limits of an arm for a controller period dt_s [s]. Arrays (2·na,) [kPa]."""

    p_min_kpa: np.ndarray
    p_max_kpa: np.ndarray
    slew_per_step_kpa: np.ndarray

    @staticmethod
    def of(params: ArmParams, dt_s: float) -> CommandLimits:
        pn = ArmPneumatics(params)
        lo, hi = pn.pressure_limits_kpa()
        return CommandLimits(lo, hi, pn.slew_kpa_per_s() * dt_s)

    def enforce(self, u_kpa: np.ndarray, u_prev_kpa: np.ndarray | None) -> tuple[np.ndarray, bool]:
        """Clip u to the slew box around u_prev and to [p_min, p_max]; non-finite entries of u hold
        u_prev (or p_min with no previous command); non-finite entries of u_prev count as p_min.
        Returns (u, changed). The final guarantee: whatever a solver returns, the command sent is
        finite and within limits. (np.maximum then np.minimum: np.clip's values, without its overhead.)"""
        lo, hi = self.p_min_kpa, self.p_max_kpa
        u = np.array(u_kpa, dtype=float, copy=True).reshape(-1)
        if u.shape != lo.shape:
            raise ShapeError("u_kpa", u.shape, lo.shape)
        prev = None
        if u_prev_kpa is not None:
            prev = np.array(u_prev_kpa, dtype=float, copy=True).reshape(-1)
            if prev.shape != lo.shape:
                raise ShapeError("u_prev_kpa", prev.shape, lo.shape)
            finite = np.isfinite(prev)
            if not finite.all():
                prev = np.where(finite, prev, lo)
            prev = np.minimum(np.maximum(prev, lo), hi)
        bad = ~np.isfinite(u)
        any_bad = bool(bad.any())
        if any_bad:
            u[bad] = (prev if prev is not None else lo)[bad]
        out = u
        if prev is not None:
            out = np.minimum(np.maximum(out, prev - self.slew_per_step_kpa), prev + self.slew_per_step_kpa)
        out = np.minimum(np.maximum(out, lo), hi)
        changed = any_bad or bool((np.abs(out - u) > 1e-9).any())
        return out, changed


def check_mpc_settings(params: ArmParams, weights, dt_s: float, horizon: int) -> None:
    """Reject MPC settings no controller can honour: the target pressure P_T outside a joint's command
    range (the cost would pull against the box forever), a non-positive period or horizon."""
    if not (np.isfinite(dt_s) and dt_s > 0.0):
        raise InfeasibleSettingsError(f"dt_s = {dt_s!r} s: the control period must be > 0")
    if int(horizon) < 1:
        raise InfeasibleSettingsError(f"horizon = {horizon!r}: at least one prediction step is needed")
    for j in params.actuated_joints():
        if not j.p_min_kpa <= weights.p_target_kpa <= j.p_max_kpa:
            raise InfeasibleSettingsError(
                f"p_target_kpa = {weights.p_target_kpa:.6g} kPa is outside joint '{j.name}' command range "
                f"[{j.p_min_kpa:.6g}, {j.p_max_kpa:.6g}] kPa")


def check_goal(params: ArmParams, goal_rad: np.ndarray) -> np.ndarray:
    """Validate a goal (na,) for the actuated joints: finite and within joint limits, else raise."""
    goal = real_array("goal_rad", goal_rad).reshape(-1)
    idx = params.actuated_indices
    if goal.shape != (len(idx),):
        raise ShapeError("goal_rad", goal.shape, (len(idx),))
    if not np.isfinite(goal).all():
        raise NonFiniteError("goal_rad", goal)
    lo, hi = params.actuated_q_limits_rad
    if not ((goal < lo) | (goal > hi)).any():
        return goal
    for g, i in zip(goal, idx, strict=True):   # name the first joint out of its limits
        j = params.joints[i]
        if not j.q_min_rad <= g <= j.q_max_rad:
            raise GoalOutOfLimitsError(j.name, float(g), (j.q_min_rad, j.q_max_rad))
    return goal


def check_estimate(params: ArmParams, estimate: StateEstimate) -> None:
    """Raise on wrong shapes or non-finite values in an estimate."""
    n, na = params.n_joints, params.n_actuated
    q, v, p = estimate.q_rad, estimate.v_rad_s, estimate.p_kpa
    if (type(q) is np.ndarray and type(v) is np.ndarray and type(p) is np.ndarray     # the usual case at once
            and q.dtype.kind == v.dtype.kind == p.dtype.kind == "f"
            and q.shape == v.shape == (n,) and p.shape == (2 * na,)
            and np.isfinite(q).all() and np.isfinite(v).all() and np.isfinite(p).all()):
        return
    checks = (("q_rad", estimate.q_rad, (n,)), ("v_rad_s", estimate.v_rad_s, (n,)),
              ("p_kpa", estimate.p_kpa, (2 * na,)))
    for name, arr, shape in checks:
        a = arr if isinstance(arr, np.ndarray) and arr.dtype == np.float64 else real_array(f"estimate.{name}", arr)
        if a.shape != shape:
            raise ShapeError(f"estimate.{name}", a.shape, shape)
        if not np.isfinite(a).all():
            raise NonFiniteError(f"estimate.{name}", a)


def check_reset(params: ArmParams, estimate: StateEstimate, u_prev_kpa) -> np.ndarray | None:
    """Validate a controller's reset arguments: the estimate (check_estimate) and the command in force
    u_prev_kpa (2·na,) [kPa] (finite; None allowed). Returns u_prev as a float copy (or None)."""
    check_estimate(params, estimate)
    if u_prev_kpa is None:
        return None
    from ..errors import check_vector

    return check_vector("u_prev_kpa", u_prev_kpa, 2 * params.n_actuated)
