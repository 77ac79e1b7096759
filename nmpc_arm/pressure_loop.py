"""The inner pressure loop of the simulated robot: one digital PID and one proportional spool valve
per bladder, fed from the regulated supply and venting to atmosphere.

Valve (3-port proportional spool, opening s in [-1, 1]; s > 0 connects the supply, s < 0 the
atmosphere). The flow is orifice-like, growing with the square root of the pressure drop across the
open port (linear below ``laminar_kpa``), so the pressure rate of a bladder is

    dP/dt = K·s·f(Δ) − leak·P,   Δ = P_supply − P (s > 0)  or  P − P_atm (s < 0),
    f(Δ) = Δ / sqrt(|Δ| + laminar_kpa),   K = max_rate / f(P_supply − P_atm)          [kPa/s]

so ``max_rate_kpa_per_s`` is the rate of an empty bladder with the valve fully open to the supply.

PID (run once per plant step, ≈ 1 kHz, valve opening held over the step): a wanted pressure rate
r = kp·e + ki·∫e + kd·de/dt + leak·(P − P_atm) (e = Pd − P; the last term compensates the known leak)
is turned into a valve opening by inverting the orifice law, s = clip(r / (K·f(Δ)), −1, 1).
Unsaturated, the loop is therefore linear, and with ki = kd = 0 (the defaults) a small step is exactly
first order, P/Pd = kp / (s + kp) — tuned with kp = alpha of the joint, the paper's identified lag
1/alpha. A large step saturates the valve: the pressure then rises at the (orifice-limited,
pressure-dependent) valve rate, slower than the first-order model says. Commands are clipped
physically to [P_atm, P_supply] before the PID (the valve cannot make more than the supply).

Pressures are gauge [kPa]; rates [kPa/s]; times [s].
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .errors import ParameterError
from .params import P_ATM_KPA, SUPPLY_KPA, ArmParams


@dataclass(frozen=True)
class PressureLoopConfig:
    """Valve and PID settings shared by every bladder.

    supply_kpa, atm_kpa: supply and vent pressures (gauge) [kPa].
    max_rate_kpa_per_s: rate of an empty bladder with the valve fully open to the supply [kPa/s].
    laminar_kpa: pressure drop below which the orifice flow becomes linear (regularises sqrt) [kPa].
    leak_per_s: bladder leakage to atmosphere, dP/dt = −leak·P [1/s].
    kp_scale: kp = kp_scale·alpha of each joint [1/s]; 1 gives the joint's identified time constant.
    ki_per_s2: integral gain [1/s²] (0: none; non-zero adds a slow doublet to the first-order response).
    kd: derivative gain on the error [-] (0: none).
    """

    supply_kpa: float = SUPPLY_KPA
    atm_kpa: float = P_ATM_KPA
    max_rate_kpa_per_s: float = 900.0
    laminar_kpa: float = 1.0
    leak_per_s: float = 0.5
    kp_scale: float = 1.0
    ki_per_s2: float = 0.0
    kd: float = 0.0

    def __post_init__(self) -> None:
        where = "PressureLoopConfig"
        for name in (
            "supply_kpa",
            "atm_kpa",
            "max_rate_kpa_per_s",
            "laminar_kpa",
            "leak_per_s",
            "kp_scale",
            "kd",
        ):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ParameterError(name, v, "a finite number", where)
        if not self.supply_kpa > self.atm_kpa:
            raise ParameterError("supply_kpa", self.supply_kpa, f"> atm_kpa = {self.atm_kpa}", where)
        for name in ("max_rate_kpa_per_s", "laminar_kpa", "kp_scale"):
            if getattr(self, name) <= 0.0:
                raise ParameterError(name, getattr(self, name), "> 0", where)
        for name in ("leak_per_s", "ki_per_s2", "kd"):
            if getattr(self, name) < 0.0:
                raise ParameterError(name, getattr(self, name), ">= 0", where)


@dataclass(frozen=True)
class ArrayOps:
    """The few elementwise primitives the valve law needs, for numpy arrays or CasADi symbols, so the
    loop is written once and evaluated numerically or compiled into the plant's CasADi step."""

    where: Callable
    fmax: Callable
    fmin: Callable
    sqrt: Callable
    fabs: Callable
    const: Callable


NUMPY_OPS = ArrayOps(np.where, np.maximum, np.minimum, np.sqrt, np.abs, np.asarray)
CASADI_OPS = ArrayOps(ca.if_else, ca.fmax, ca.fmin, ca.sqrt, ca.fabs, lambda a: ca.DM(np.asarray(a, float)))


class PressureLoop:
    """PIDs and valves of all 2·na bladders of an arm (interleaved P0, P1 as in pneumatics.py).

    The PID state (integral, previous error) lives here; the bladder pressures are part of the
    plant state and are integrated by the plant with ``rate``.
    """

    def __init__(self, params: ArmParams, config: PressureLoopConfig = PressureLoopConfig()) -> None:
        self.config = config
        alpha = np.repeat([j.alpha_per_s for j in params.actuated_joints()], 2).astype(float)
        self.kp_per_s = config.kp_scale * alpha
        self.ki_per_s2 = config.ki_per_s2
        self.k_valve = config.max_rate_kpa_per_s / self.orifice(config.supply_kpa - config.atm_kpa)
        self.n = alpha.size
        self.reset()

    def orifice(self, dp_kpa, ops: ArrayOps = NUMPY_OPS):
        """f(Δ) = Δ / sqrt(|Δ| + laminar) [sqrt(kPa)]: sqrt-like orifice flow, linear near Δ = 0."""
        return dp_kpa / ops.sqrt(ops.fabs(dp_kpa) + self.config.laminar_kpa)

    @property
    def stateless(self) -> bool:
        """True when the PID has no memory (ki = kd = 0, the defaults): one step is a pure function."""
        return not self.ki_per_s2 and not self.config.kd

    def _valve(self, p_kpa, want, ops: ArrayOps):
        """Valve opening for a wanted rate (inverting the orifice law) -> (gain, c0, sign, raw, opening)."""
        cfg = self.config
        up = want >= 0.0
        c0 = ops.where(up, cfg.supply_kpa, -cfg.atm_kpa)
        sign = ops.where(up, -1.0, 1.0)
        dp = c0 + sign * p_kpa  # pressure drop across the open port
        cap = self.k_valve * self.orifice(ops.fmax(dp, 0.0), ops)  # the fastest rate the valve can give
        raw = want / ops.fmax(cap, 1e-12)
        opening = ops.fmin(ops.fmax(raw, -1.0), 1.0)
        return self.k_valve * opening, c0, sign, raw, opening

    def stateless_update(self, p_kpa, pd_kpa, ops: ArrayOps = NUMPY_OPS):
        """The memoryless (ki = kd = 0) PID + valve -> (gain, c0, sign, opening); numpy or CasADi."""
        cfg = self.config
        want = ops.const(self.kp_per_s) * (pd_kpa - p_kpa)
        if cfg.leak_per_s:
            want = want + cfg.leak_per_s * (p_kpa - cfg.atm_kpa)
        gain, c0, sign, _, opening = self._valve(p_kpa, want, ops)
        return gain, c0, sign, opening

    def reset(self) -> None:
        """Clear the PID integrators and derivative memory."""
        self.integral = np.zeros(self.n)
        self._e_prev: np.ndarray | None = None
        self.opening = np.zeros(self.n)

    def setpoint(self, pd_kpa: np.ndarray) -> np.ndarray:
        """Commands clipped physically to [atm, supply] (what the PID can aim for) [kPa]."""
        return np.clip(pd_kpa, self.config.atm_kpa, self.config.supply_kpa)

    def update(self, p_kpa: np.ndarray, pd_kpa: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One PID update (period dt_s [s]) for pressures p and set points pd (2·na,) [kPa].

        Sets ``opening`` (valve openings in [-1, 1], held over the next dt_s) and returns the rate
        coefficients (gain, c0, sign) with dP/dt = gain·f(c0 + sign·P) − leak·(P − atm) (for rate_with).
        """
        cfg = self.config
        e = pd_kpa - p_kpa
        want = self.kp_per_s * e
        if cfg.leak_per_s:
            want = want + cfg.leak_per_s * (p_kpa - cfg.atm_kpa)
        if self.ki_per_s2:
            want = want + self.ki_per_s2 * self.integral
        if cfg.kd:
            if self._e_prev is not None:
                want = want + cfg.kd * (e - self._e_prev) / dt_s
            self._e_prev = e
        gain, c0, sign, raw, self.opening = self._valve(p_kpa, want, NUMPY_OPS)
        if self.ki_per_s2:  # conditional integration (anti-windup): only while the valve is not saturated
            self.integral = self.integral + np.where(np.abs(raw) <= 1.0, e * dt_s, 0.0)
        return gain, c0, sign

    def rate_coefficients(self, opening: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(gain, c0, sign) with dP/dt = gain·f(c0 + sign·P) − leak·(P − atm) for held openings."""
        cfg = self.config
        up = opening >= 0.0
        return (self.k_valve * opening, np.where(up, cfg.supply_kpa, -cfg.atm_kpa), np.where(up, -1.0, 1.0))

    def rate(self, p_kpa: np.ndarray, opening: np.ndarray) -> np.ndarray:
        """dP/dt [kPa/s] of bladders at pressures p with valve openings held at `opening`."""
        return self.rate_with(p_kpa, *self.rate_coefficients(opening))

    def rate_with(self, p_kpa, gain, c0, sign, ops: ArrayOps = NUMPY_OPS):
        """dP/dt [kPa/s] from precomputed rate_coefficients (the fast path of rate); numpy or CasADi."""
        dp = c0 + sign * p_kpa
        out = gain * dp / ops.sqrt(ops.fabs(dp) + self.config.laminar_kpa)
        leak = self.config.leak_per_s
        return out - leak * (p_kpa - self.config.atm_kpa) if leak else out
