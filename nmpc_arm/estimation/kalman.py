"""Shared filter code of the joint-state estimators.

* ``KalmanSettings`` / ``JointKalman``: independent per-joint Kalman filters with a constant-velocity
  ('cv', state [q, v], white acceleration) or constant-acceleration ('ca', state [q, v, a], white jerk)
  model, discretised exactly for any step, correcting with a direct angle measurement.
* ``FilteredJointEstimator``: the Estimator machinery both sensors share: time ordering of readings,
  latency (the filter state is kept at the last fused sample; the estimate is a prediction to t_s),
  rejection of NaN / invalid / stale samples (predict through them, flag ``degraded``), the pressure
  channel, and the long-outage ``SensorError``. Subclasses only turn one reading into joint-angle
  measurements (``_measure``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import NonFiniteError, ParameterError, SensorError, ShapeError
from ..params import ArmParams
from ..signals import PressureReading, Reading, StateEstimate

_MODELS = ("cv", "ca")


def _positive(where: str, name: str, value: float, allow_zero: bool = False) -> float:
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    ok = ok and (value >= 0.0 if allow_zero else value > 0.0)
    if not ok:
        raise ParameterError(name, value, ">= 0 and finite" if allow_zero else "> 0 and finite", where)
    return float(value)


@dataclass(frozen=True)
class KalmanSettings:
    """Per-joint kinematic Kalman filter settings.

    model: 'cv' (state q, v; white acceleration) or 'ca' (state q, v, a; white jerk).
    process_noise: spectral density of the white acceleration [rad²/s³] ('cv') or jerk [rad²/s⁵] ('ca').
    init_q_std_rad, init_v_std_rad_s, init_a_std_rad_s2: standard deviations after reset() (the arm is
    at rest at known angles).
    """

    model: str = "cv"
    process_noise: float = 10.0
    init_q_std_rad: float = 1e-3
    init_v_std_rad_s: float = 1e-2
    init_a_std_rad_s2: float = 1.0

    def __post_init__(self) -> None:
        if self.model not in _MODELS:
            raise ParameterError("model", self.model, f"one of {_MODELS}", "KalmanSettings")
        for name in ("process_noise", "init_q_std_rad", "init_v_std_rad_s", "init_a_std_rad_s2"):
            object.__setattr__(self, name, _positive("KalmanSettings", name, getattr(self, name)))

    @property
    def order(self) -> int:
        """Filter states per joint (2 for 'cv', 3 for 'ca')."""
        return 2 if self.model == "cv" else 3

    def transition(self, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        """(F, Q) of one step of dt_s [s]: exact discretisation of the continuous white-noise model."""
        dt = float(dt_s)
        qn = self.process_noise
        if self.model == "cv":
            f = np.array([[1.0, dt], [0.0, 1.0]])
            q = qn * np.array([[dt**3 / 3.0, dt**2 / 2.0], [dt**2 / 2.0, dt]])
        else:
            f = np.array([[1.0, dt, dt**2 / 2.0], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
            q = qn * np.array([
                [dt**5 / 20.0, dt**4 / 8.0, dt**3 / 6.0],
                [dt**4 / 8.0, dt**3 / 3.0, dt**2 / 2.0],
                [dt**3 / 6.0, dt**2 / 2.0, dt],
            ])
        return f, q


class JointKalman:
    """n independent kinematic Kalman filters (one per joint), all at one time t_s.

    x: (n, k) filter states [q, v(, a)] per joint; P: (n, k, k) covariances.
    """

    def __init__(self, n: int, settings: KalmanSettings) -> None:
        self.n, self.settings = int(n), settings
        self.k = settings.order
        self.t_s = 0.0
        self.x = np.zeros((self.n, self.k))
        self.P = np.zeros((self.n, self.k, self.k))
        self.reset(0.0, np.zeros(self.n))

    def reset(self, t_s: float, q_rad: np.ndarray, v_rad_s: np.ndarray | None = None) -> None:
        """Start at t_s [s] from angles q_rad (n,) and velocities v_rad_s (n,) (default 0)."""
        s = self.settings
        self.t_s = float(t_s)
        self.x = np.zeros((self.n, self.k))
        self.x[:, 0] = q_rad
        self.x[:, 1] = 0.0 if v_rad_s is None else v_rad_s
        std = [s.init_q_std_rad, s.init_v_std_rad_s, s.init_a_std_rad_s2][: self.k]
        self.P = np.broadcast_to(np.diag(np.square(std)), (self.n, self.k, self.k)).copy()

    def predicted(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """(x, P) predicted to t_s [s] (>= self.t_s) without changing the filter."""
        dt = float(t_s) - self.t_s
        if dt < 0.0:
            raise ParameterError("t_s", t_s, f">= filter time {self.t_s:.9g} s", "JointKalman.predicted")
        if dt == 0.0:
            return self.x.copy(), self.P.copy()
        f, q = self.settings.transition(dt)
        x = self.x @ f.T
        p = np.einsum("ij,njk,lk->nil", f, self.P, f) + q
        return x, p

    def predict(self, t_s: float) -> None:
        """Advance the filter to t_s [s]."""
        self.x, self.P = self.predicted(t_s)
        self.t_s = float(t_s)

    def correct(self, z_rad: np.ndarray, r_rad2: np.ndarray, mask: np.ndarray) -> None:
        """Fuse angle measurements z_rad (n,) with variances r_rad2 (n,) [rad²] where mask (n,) is True."""
        idx = np.flatnonzero(mask)
        if idx.size == 0:
            return
        p = self.P[idx]                               # (m, k, k)
        ph = p[:, :, 0]                               # P·Hᵀ, H = [1, 0, ...]
        s = p[:, 0, 0] + np.asarray(r_rad2, float)[idx]
        gain = ph / s[:, None]                        # (m, k)
        innov = np.asarray(z_rad, float)[idx] - self.x[idx, 0]
        self.x[idx] += gain * innov[:, None]
        # Joseph form keeps P symmetric positive definite.
        ikh = np.eye(self.k)[None] - gain[:, :, None] * np.eye(self.k)[0][None, None, :]
        self.P[idx] = (np.einsum("nij,njk,nlk->nil", ikh, p, ikh)
                       + np.asarray(r_rad2, float)[idx, None, None] * gain[:, :, None] * gain[:, None, :])


@dataclass(frozen=True)
class Measurement:
    """Joint-angle measurements from one sensor sample: z_rad (n,), r_rad2 (n,) variances [rad²],
    mask (n,) True where a joint was measured; complete: False when part of the sample was unusable."""

    z_rad: np.ndarray
    r_rad2: np.ndarray
    mask: np.ndarray
    complete: bool = True


class FilteredJointEstimator:
    """Estimator machinery shared by the mocap and IMU estimators (see the module docstring).

    params: the arm; kalman: per-joint filter settings; max_outage_s [s]: longest time without a valid
    joint-sensor (or pressure) sample before update() raises SensorError; degraded_after_s [s]: the
    estimate is flagged degraded while the newest valid sample is older than this (or when a sample
    in this call was rejected); pressure_tau_s [s]: first-order low-pass time constant of the
    measured pressures (0: the latest reading as is).
    """

    sensor_name = "joint sensor"

    def __init__(self, params: ArmParams, *, kalman: KalmanSettings | None = None, max_outage_s: float = 0.2,
                 degraded_after_s: float = 0.02, pressure_tau_s: float = 0.0) -> None:
        where = type(self).__name__
        self.params = params
        self.kalman_settings = kalman if kalman is not None else KalmanSettings()
        if not isinstance(self.kalman_settings, KalmanSettings):
            raise ParameterError("kalman", kalman, "a KalmanSettings", where)
        self.max_outage_s = _positive(where, "max_outage_s", max_outage_s)
        self.degraded_after_s = _positive(where, "degraded_after_s", degraded_after_s)
        if self.degraded_after_s > self.max_outage_s:
            raise ParameterError("degraded_after_s", degraded_after_s, f"<= max_outage_s = {max_outage_s}",
                                 where)
        self.pressure_tau_s = _positive(where, "pressure_tau_s", pressure_tau_s, allow_zero=True)
        self.n, self.np_ = params.n_joints, 2 * params.n_actuated
        self._kf = JointKalman(self.n, self.kalman_settings)
        self.reset(0.0, np.zeros(self.n), np.zeros(self.np_))

    # ------------------------------------------------------------------ protocol
    def reset(self, t_s: float, q_rad: np.ndarray, p_kpa: np.ndarray) -> None:
        """Start at rest at t_s [s] from known angles q_rad (n,) [rad] and pressures p_kpa (2·na,) [kPa]."""
        q = self._vector("q_rad", q_rad, self.n)
        p = self._vector("p_kpa", p_kpa, self.np_)
        t = float(t_s)
        if not math.isfinite(t):
            raise NonFiniteError("t_s", t_s)
        self._kf.reset(t, q)
        self._t_last_update = t
        self._t_joint_valid = t
        self._p_kpa = p.copy()
        self._t_p_valid = np.full(self.np_, t)     # per channel: time of the newest valid value
        self._t_p_reading = t                      # newest pressure reading fused

    def update(self, t_s: float, readings: Sequence[Reading]) -> StateEstimate:
        """Fuse readings (each taken at its own t_s <= t_s, any order) and return the estimate at t_s [s]."""
        t = float(t_s)
        if not math.isfinite(t):
            raise NonFiniteError("t_s", t_s)
        if t < self._t_last_update:
            raise ParameterError("t_s", t, f">= the previous update time {self._t_last_update:.9g} s",
                                 type(self).__name__)
        rejected = False
        for reading in sorted(readings, key=_sort_key):
            tr = _reading_time(reading)
            if isinstance(reading, PressureReading):
                rejected |= not self._fuse_pressure(reading, tr, t)
            elif self._is_joint_reading(reading):
                rejected |= not self._fuse_joint(reading, tr, t)
            # other sensors' readings are not ours: ignored
        self._t_last_update = t
        self._check_outage(self.sensor_name, t - self._t_joint_valid)
        self._check_outage("pressure", t - float(self._t_p_valid.min()) if self.np_ else 0.0)
        x, _ = self._kf.predicted(t)
        stale = (t - self._t_joint_valid > self.degraded_after_s
                 or (self.np_ > 0 and t - float(self._t_p_valid.min()) > self.degraded_after_s))
        return StateEstimate(t_s=t, q_rad=x[:, 0].copy(), v_rad_s=x[:, 1].copy(), p_kpa=self._p_kpa.copy(),
                             degraded=bool(rejected or stale))

    # ------------------------------------------------------------------ read-only views
    @property
    def filter_time_s(self) -> float:
        """Time [s] of the newest fused joint-sensor sample (the filter's own time)."""
        return self._kf.t_s

    def covariance(self) -> np.ndarray:
        """(n, k, k) filter covariances at the filter time (copy)."""
        return self._kf.P.copy()

    # ------------------------------------------------------------------ for subclasses
    def _is_joint_reading(self, reading: Reading) -> bool:
        raise NotImplementedError

    def _measure(self, reading: Reading, x_prior: np.ndarray) -> Measurement | None:
        """Joint-angle measurements from one reading (None: unusable); x_prior (n, k) the filter's
        prediction [q, v(, a)] per joint at the reading's time."""
        raise NotImplementedError

    # ------------------------------------------------------------------ internals
    def _vector(self, name: str, value: np.ndarray, size: int) -> np.ndarray:
        a = np.asarray(value, dtype=float).reshape(-1)
        if a.shape != (size,):
            raise ShapeError(name, np.shape(value), (size,))
        if not np.all(np.isfinite(a)):
            raise NonFiniteError(name, value)
        return a

    def _check_outage(self, sensor: str, outage_s: float) -> None:
        if outage_s > self.max_outage_s:
            raise SensorError(sensor, outage_s, self.max_outage_s)

    def _fuse_joint(self, reading: Reading, tr: float, t: float) -> bool:
        """Fuse one joint-sensor reading; False when it was rejected (stale, future, non-finite, invalid)."""
        if not math.isfinite(tr) or tr <= self._kf.t_s or tr > t:
            return False
        x_prior, _ = self._kf.predicted(tr)
        meas = self._measure(reading, x_prior)
        if meas is None or not meas.mask.any():
            return False
        self._kf.predict(tr)
        self._kf.correct(meas.z_rad, meas.r_rad2, meas.mask)
        if meas.mask.all():
            self._t_joint_valid = tr
        return bool(meas.complete and meas.mask.all())

    def _fuse_pressure(self, reading: PressureReading, tr: float, t: float) -> bool:
        if not math.isfinite(tr) or tr < self._t_p_reading or tr > t:
            return False
        p = np.asarray(reading.p_kpa, dtype=float).reshape(-1)
        if p.shape != (self.np_,):
            raise ShapeError("PressureReading.p_kpa", np.shape(reading.p_kpa), (self.np_,))
        ok = np.isfinite(p)
        if self.pressure_tau_s > 0.0:
            w = 1.0 - np.exp(-(tr - self._t_p_valid) / self.pressure_tau_s)
            self._p_kpa[ok] += w[ok] * (p[ok] - self._p_kpa[ok])
        else:
            self._p_kpa[ok] = p[ok]
        self._t_p_valid[ok] = tr
        self._t_p_reading = tr
        return bool(ok.all())


def _reading_time(reading: Reading) -> float:
    """The reading's time [s]; NaN when missing or not a number."""
    try:
        return float(reading.t_s)
    except (TypeError, ValueError, AttributeError):
        return math.nan


def _sort_key(reading: Reading) -> float:
    t = _reading_time(reading)
    return t if math.isfinite(t) else -math.inf   # unusable times first; they are rejected anyway


__all__ = ["FilteredJointEstimator", "JointKalman", "KalmanSettings", "Measurement"]
