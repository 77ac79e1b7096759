"""Logged open-loop experiments and the excitation signals that produce them.

A log holds, at uniform sample times t_s (N,) [s]: measured joint angles q_rad (N, n) [rad] (all joints,
passive included), measured bladder pressures p_kpa (N, 2·na) [kPa] and the commanded pressures
pd_kpa (N, 2·na) [kPa] held from t_s[k] to t_s[k+1] (interleaved P0, P1 per actuated joint, as in
nmpc_arm.pneumatics). Optionally accel: the accelerometer readings of a one-joint arm at the same times
(sysid.accel.AccelLog), which the joint fit then compares with its simulation instead of the angle.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.signal import chirp

from ..errors import NmpcArmError, NonFiniteError, ParameterError, ShapeError
from ..params import ArmParams
from ..pneumatics import ArmPneumatics
from .accel import AccelLog

# Hold times [s] of the 'prbs' excitation. With 0.4–2 s (the steps' holds, used until issue 12) a grub's
# common parameter scale was 2.5 % (std) off under the default pressure noise in 40 s; 0.05–0.25 s: 0.9 %.
PRBS_HOLD_S = (0.05, 0.25)
MIN_SAMPLES = 200  # below this no fit is attempted (the smoothing window alone is ~30 samples)


class InsufficientExcitationError(NmpcArmError, ValueError):
    """The data cannot determine the parameters (too short, or a regressor too ill-conditioned).

    Attributes: what (joint or bladder), value (the figure that failed), limit.
    """

    def __init__(self, what: str, value: float, limit: float, reason: str) -> None:
        self.what, self.value, self.limit = what, value, limit
        super().__init__(f"{what}: not enough excitation: {reason} ({value:.4g}, limit {limit:.4g})")


@dataclass(frozen=True)
class ExperimentLog:
    """One open-loop experiment (see module docstring for shapes and units); validated on construction."""

    t_s: np.ndarray
    q_rad: np.ndarray
    p_kpa: np.ndarray
    pd_kpa: np.ndarray
    accel: AccelLog | None = None

    def __post_init__(self) -> None:
        arrays = {name: np.array(getattr(self, name), dtype=float) for name in ("t_s", "q_rad", "p_kpa", "pd_kpa")}
        t = arrays["t_s"]
        if t.ndim != 1:
            raise ShapeError("t_s", t.shape, "(N,)")
        n_samples = t.shape[0]
        for name in ("q_rad", "p_kpa", "pd_kpa"):
            a = arrays[name]
            if a.ndim == 1:
                a = arrays[name] = a.reshape(-1, 1)
            if a.ndim != 2 or a.shape[0] != n_samples:
                raise ShapeError(name, a.shape, f"({n_samples}, m): one row per sample time")
        if arrays["p_kpa"].shape != arrays["pd_kpa"].shape:
            raise ShapeError("p_kpa", arrays["p_kpa"].shape, f"{arrays['pd_kpa'].shape} (as pd_kpa)")
        for name, a in arrays.items():
            bad = ~np.isfinite(a)
            if bad.any():
                k = int(np.argwhere(bad)[0][0])
                raise NonFiniteError(name, f"{int(bad.sum())} non-finite entries, first at sample {k} (t index)")
        if n_samples < MIN_SAMPLES:
            raise InsufficientExcitationError("log", n_samples, MIN_SAMPLES, "too few samples")
        dt = np.diff(t)
        if not (dt.min() > 0 and np.ptp(dt) <= 1e-6 * dt.mean() + 1e-12):
            raise ParameterError("t_s", f"steps {dt.min():.6g}..{dt.max():.6g} s", "uniform, increasing sample times",
                                 "ExperimentLog")
        for name, a in arrays.items():
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        if self.accel is not None:
            if self.accel.f_m_s2.shape[0] != n_samples:
                raise ShapeError("accel.f_m_s2", self.accel.f_m_s2.shape, f"({n_samples}, 2): one row per sample time")
            if not 0 <= self.accel.joint < arrays["q_rad"].shape[1]:
                raise ParameterError("accel.joint", self.accel.joint, f"a joint index < {arrays['q_rad'].shape[1]}",
                                     "ExperimentLog")

    @property
    def dt_s(self) -> float:
        """Sample period [s]."""
        return float((self.t_s[-1] - self.t_s[0]) / (len(self.t_s) - 1))

    @property
    def n_samples(self) -> int:
        return len(self.t_s)

    def check_matches(self, params: ArmParams) -> None:
        """Raise ShapeError unless the columns fit params (n joints, 2·na bladders)."""
        if self.q_rad.shape[1] != params.n_joints:
            raise ShapeError("q_rad", self.q_rad.shape, f"(N, {params.n_joints}) for '{params.name}'")
        if self.p_kpa.shape[1] != 2 * params.n_actuated:
            raise ShapeError("p_kpa", self.p_kpa.shape, f"(N, {2 * params.n_actuated}) for '{params.name}'")

    def segment(self, start: int, stop: int) -> ExperimentLog:
        """Samples start..stop-1 as a new log."""
        acc = None if self.accel is None else replace(self.accel, f_m_s2=self.accel.f_m_s2[start:stop])
        return ExperimentLog(self.t_s[start:stop], self.q_rad[start:stop], self.p_kpa[start:stop],
                             self.pd_kpa[start:stop], acc)


# --------------------------------------------------------------------------- excitation


def slew_limit(pd_kpa: np.ndarray, dt_s: float, slew_kpa_per_s: np.ndarray, start_kpa: np.ndarray | None = None
               ) -> np.ndarray:
    """Rate-limit a command sequence pd (N, m) [kPa] to |ΔPd| <= slew·dt per sample (m,) [kPa/s]."""
    pd = np.array(pd_kpa, dtype=float)
    step = np.asarray(slew_kpa_per_s, dtype=float) * dt_s
    prev = pd[0].copy() if start_kpa is None else np.asarray(start_kpa, dtype=float)
    for k in range(pd.shape[0]):
        prev = prev + np.clip(pd[k] - prev, -step, step)
        pd[k] = prev
    return pd


def _hold_levels(rng: np.random.Generator, n: int, dt_s: float, hold_s: tuple[float, float], draw) -> np.ndarray:
    """Piecewise-constant signal (n,) with random hold times in hold_s [s] and levels from draw()."""
    out = np.empty(n)
    k = 0
    while k < n:
        length = max(1, int(round(rng.uniform(*hold_s) / dt_s)))
        out[k:k + length] = draw()
        k += length
    return out


def _limit_spans(joint, limit_fraction: float) -> tuple[float, float]:
    """Pressure above p_min [kPa] at which bladder 0 (1) alone holds the joint statically at
    limit_fraction·q_max (q_min): k_s(q)·q = gamma·ΔP."""
    out = []
    for q_lim, gamma in ((joint.q_max_rad, joint.gamma0_nm_per_kpa), (joint.q_min_rad, joint.gamma1_nm_per_kpa)):
        q = abs(limit_fraction * q_lim)
        out.append(float(joint.stiffness_nm_per_rad(q) * q / gamma))
    return out[0], out[1]


def excitation(params: ArmParams, seconds: float, dt_s: float, *, kind: str = "mixed",
               joints: tuple[int, ...] | None = None, seed: int = 0, amplitude: float = 0.75,
               hold_s: tuple[float, float] = (0.4, 2.0), prbs_hold_s: tuple[float, float] = PRBS_HOLD_S,
               limit_fraction: float = 0.7) -> np.ndarray:
    """Open-loop pressure commands (N, 2·na) [kPa] for identification, within limits and slew.

    Each excited joint gets a differential signal d(t) in [-1, 1] (bladder 0 for d > 0, bladder 1 for
    d < 0) on top of a co-contraction c(t) in [0, 1] on both bladders (it moves the joint little but
    separates gamma0 from gamma1). kind: 'steps' (d: 0, +level, 0, -level, ...; c: random steps;
    hold times hold_s [s]), 'prbs' (random levels with random hold times prbs_hold_s [s]: short, so
    that the signal is mostly slew-limited transitions), 'chirp' (d: logarithmic sweep 0.05–3 Hz; c:
    slow cosine), 'mixed' (steps, prbs, chirp in equal thirds). The steps give the large static
    deflections (k2, the gamma0/gamma1 split); the fast prbs carries the inertial torque that fixes the
    common scale of the joint parameters (docs/sysid.md, "Beyond the presets").
    joints: indices (into params.joints) of the actuated joints to excite (others stay at p_min);
    default all. amplitude in (0, 1]: fraction of the pressure range
    used, and further reduced so that one bladder alone would hold the joint (by the nominal stiffness
    in params, gravity ignored) at no more than limit_fraction of its joint limit. Seconds [s], dt_s
    [s]: the command period.
    """
    if kind not in ("steps", "prbs", "chirp", "mixed"):
        raise ParameterError("kind", kind, "'steps', 'prbs', 'chirp' or 'mixed'", "excitation")
    if not (0.0 < amplitude <= 1.0):
        raise ParameterError("amplitude", amplitude, "in (0, 1]", "excitation")
    if not (np.isfinite(seconds) and seconds > 0 and np.isfinite(dt_s) and dt_s > 0):
        raise ParameterError("seconds, dt_s", (seconds, dt_s), "> 0", "excitation")
    pn = ArmPneumatics(params)
    p_lo, p_hi = pn.pressure_limits_kpa()
    n = int(round(seconds / dt_s))
    act = params.actuated_indices
    chosen = act if joints is None else tuple(joints)
    for i in chosen:
        if i not in act:
            raise ParameterError("joints", i, f"indices of actuated joints {act}", "excitation")
    if kind == "mixed":
        parts = [excitation(params, seconds / 3, dt_s, kind=k, joints=joints, seed=seed + s,
                            amplitude=amplitude, hold_s=hold_s, prbs_hold_s=prbs_hold_s,
                            limit_fraction=limit_fraction)
                 for s, k in enumerate(("steps", "prbs", "chirp"))]
        pd = np.vstack(parts)
        pd = np.vstack([pd, np.repeat(pd[-1:], max(0, n - len(pd)), axis=0)])[:n]
        return slew_limit(pd, dt_s, pn.slew_kpa_per_s(), start_kpa=p_lo)
    rng = np.random.default_rng(seed)
    t = np.arange(n) * dt_s
    pd = np.repeat(p_lo[None, :], n, axis=0)
    for i in chosen:
        k = act.index(i)
        cols = (2 * k, 2 * k + 1)
        lo, full = p_lo[cols[0]], amplitude * (p_hi[cols[0]] - p_lo[cols[0]])
        spans = np.minimum(full, _limit_spans(params.joints[i], limit_fraction))
        c_span = max(0.0, full - float(spans.min()))  # co-contraction range under the differential
        if kind == "steps":
            # differential: 0, +level, 0, -level, ... ; common mode: its own random steps
            d = np.zeros(n)
            k0, phase = 0, int(rng.integers(4))
            while k0 < n:
                length = max(1, int(round(rng.uniform(*hold_s) / dt_s)))
                d[k0:k0 + length] = (0.0, 1.0, 0.0, -1.0)[phase % 4] * rng.uniform(0.3, 1.0)
                phase, k0 = phase + 1, k0 + length
            c = _hold_levels(rng, n, dt_s, (2 * hold_s[0], 2 * hold_s[1]), lambda: rng.choice([0.0, rng.uniform()]))
        elif kind == "prbs":
            d = _hold_levels(rng, n, dt_s, prbs_hold_s, lambda: rng.uniform(-1.0, 1.0))
            c = _hold_levels(rng, n, dt_s, prbs_hold_s, lambda: rng.uniform(0.0, 1.0))
        else:
            t_end = max(t[-1], dt_s)
            d = chirp(t, f0=0.05, t1=t_end, f1=3.0, method="logarithmic", phi=-90.0 + 360 * rng.random())
            c = 0.5 - 0.5 * np.cos(2 * np.pi * 1.5 * t / t_end + rng.uniform(0, 2 * np.pi))
        pd[:, cols[0]] = lo + c * c_span + np.maximum(d, 0.0) * spans[0]
        pd[:, cols[1]] = lo + c * c_span + np.maximum(-d, 0.0) * spans[1]
        pd[:, cols] = np.minimum(pd[:, cols], lo + full)
    pd = np.clip(pd, p_lo, p_hi)
    return slew_limit(pd, dt_s, pn.slew_kpa_per_s(), start_kpa=p_lo)
