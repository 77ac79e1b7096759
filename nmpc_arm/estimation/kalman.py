"""Shared filter code of the joint-state estimators.

* ``KalmanSettings`` / ``JointKalman``: independent per-joint Kalman filters with a constant-velocity
  ('cv', state [q, v], white acceleration) or constant-acceleration ('ca', state [q, v, a], white jerk)
  model, discretised exactly for any step, correcting with a direct angle measurement.
* ``FilteredJointEstimator``: the Estimator machinery both sensors share: time ordering of readings,
  latency (the filter state is kept at the last fused sample; the estimate is a prediction to t_s),
  the pressure channel, and the long-outage ``SensorError`` (per joint and per pressure channel: a
  partial sample refreshes the joints it measured only). Every reading passes the plausibility gates
  of ``SampleGates`` first — stamp (none, future, stale, duplicate), non-finite or invalid content,
  pressure range and rate, frozen values, the innovation gate on angles — and a rejected one is never
  fused: the filter predicts through it, the estimate is flagged ``degraded`` and ``rejections`` counts
  it by reason. A sample after a gap longer than max_outage_s restarts the filter from its measurement
  (bounded work for any gap). Subclasses only turn one reading into joint-angle measurements
  (``_rows``, ``_measure``; ``_correct`` for a non-linear update).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

from ..errors import NonFiniteError, ParameterError, SensorError, ShapeError
from ..params import P_ATM_KPA, SUPPLY_KPA, ArmParams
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
        self._h = np.eye(self.k)[0]      # H = [1, 0, ...]: the angle is measured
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

    def restart(self, t_s: float, q_rad: np.ndarray, q_var_rad2: np.ndarray) -> None:
        """Start again at t_s [s] from angles q_rad (n,) with variances q_var_rad2 (n,), at rest."""
        self.reset(t_s, q_rad)
        self.P[:, 0, 0] = q_var_rad2

    def set_joints(self, mask: np.ndarray, q_rad: np.ndarray, q_var_rad2: np.ndarray) -> None:
        """Re-initialise the joints where mask (n,) at angles q_rad (n,), variances q_var_rad2 (n,), at rest."""
        s, idx = self.settings, np.flatnonzero(mask)
        std = [s.init_q_std_rad, s.init_v_std_rad_s, s.init_a_std_rad_s2][: self.k]
        self.x[idx] = 0.0
        self.x[idx, 0] = np.asarray(q_rad, float)[idx]
        self.P[idx] = np.diag(np.square(std))
        self.P[idx, 0, 0] = np.asarray(q_var_rad2, float)[idx]

    def predicted(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """(x, P) predicted to t_s [s] (>= self.t_s) without changing the filter."""
        dt = float(t_s) - self.t_s
        if dt < 0.0:
            raise ParameterError("t_s", t_s, f">= filter time {self.t_s:.9g} s", "JointKalman.predicted")
        if dt == 0.0:
            return self.x.copy(), self.P.copy()
        f, q = self.settings.transition(dt)
        x = self.x @ f.T
        p = f @ self.P @ f.T + q          # F P Fᵀ per joint (broadcast matmul: no einsum set-up per call)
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
        ikh = np.eye(self.k) - gain[:, :, None] * self._h
        self.P[idx] = (ikh @ p @ ikh.transpose(0, 2, 1)
                       + np.asarray(r_rad2, float)[idx, None, None] * gain[:, :, None] * gain[:, None, :])


@dataclass(frozen=True)
class Measurement:
    """Joint-angle measurements from one sensor sample: z_rad (n,), r_rad2 (n,) variances [rad²],
    mask (n,) True where a joint was measured; complete: False when part of the sample was unusable
    (incomplete: the rejection reason counted for it, e.g. 'partial' or 'frozen'); ekf: what a
    subclass's own correction needs (None: the linear angle update of JointKalman)."""

    z_rad: np.ndarray
    r_rad2: np.ndarray
    mask: np.ndarray
    complete: bool = True
    incomplete: str = "partial"
    ekf: tuple | None = None


# Why a reading (or part of one) was not fused; FilteredJointEstimator.rejections counts each.
REJECTION_REASONS = (
    "time",        # no finite stamp, or a stamp after the update time
    "stale",       # not newer than the data already fused
    "duplicate",   # the stamp of a reading already fused (never fused twice)
    "nonfinite",   # NaN / inf values
    "invalid",     # unusable content (lost markers, bad quaternion, fit residual, gravity mismatch)
    "partial",     # fused, but part of the sample was unusable (some joints or channels not updated)
    "range",       # a pressure outside the physically possible range
    "rate",        # a pressure jump faster than the valves can move it
    "frozen",      # bit-identical values with fresh stamps for longer than frozen_window_s
    "innovation",  # an angle too far from the filter's prediction (a spike)
    "model",       # a reading its model cannot explain with the predicted motion (IMU gravity magnitude)
    "reinit",      # re-initialised at the measurement after reinit_after_s of innovation / model rejections
    "gap",         # a sample after more than max_outage_s: the filter restarted from it, not predicted
)


@dataclass(frozen=True)
class SampleGates:
    """Plausibility gates every reading passes before it is fused. A failing reading (or channel, or
    joint) is not fused, is counted in FilteredJointEstimator.rejections and flags the estimate degraded.

    p_min_kpa, p_max_kpa: physically possible measured pressure [kPa]; default 20 kPa beyond atmosphere
      (0) and the 172.4 kPa supply — sensor noise and offset fit, ×10 of a loaded bladder, −1000 or
      1e300 kPa do not.
    p_rate_kpa_per_s, p_step_kpa: a channel may move from its last ACCEPTED value by at most
      p_rate·Δt + p_step [kPa] (Δt since that value). The valves fill an empty bladder at ≈ 900 kPa/s
      (pressure_loop.PressureLoopConfig); p_step covers the noise of two samples (σ ≈ 0.3 kPa each).
      The bound grows with Δt, so a channel is never locked out by a real fast change.
    innovation_sigma, innovation_floor_rad: an angle measurement farther than
      max(innovation_sigma·√S, innovation_floor_rad) from the filter's prediction (S: predicted angle
      variance + measurement variance [rad²]) is rejected — a mocap spike or a mislabelled marker; the
      floor [rad] keeps fast motion and model error in (a joint moving at 10 rad/s moves 0.03 rad between
      300 Hz samples). Only for estimators that measure angles directly (innovation_gated: mocap).
    reinit_after_s: once samples have been failing the innovation gate (or, for the IMU, the gravity check
      with the predicted motion: 'model') for this long [s] with no accepted sample in between, the next
      failing sample re-initialises the failing joints at its measurement (at rest, measurement
      variance): a diverged filter never locks itself out.
    frozen_window_s: a row (a pressure channel, a mocap frame, the accelerometer pair) that stays
      bit-identical over fresh stamps for longer than this [s] is frozen: rejected until it changes.
      None switches the check off: noise-free simulated sensors repeat exactly at rest (see
      sysid.loop.default_estimator). A real sensor's noise (a few LSB) never repeats for 50 ms.
    """

    p_min_kpa: float = P_ATM_KPA - 20.0
    p_max_kpa: float = SUPPLY_KPA + 20.0
    p_rate_kpa_per_s: float = 3000.0
    p_step_kpa: float = 10.0
    innovation_sigma: float = 6.0
    innovation_floor_rad: float = 0.1
    reinit_after_s: float = 0.05
    frozen_window_s: float | None = 0.05

    def __post_init__(self) -> None:
        where = "SampleGates"
        for name in ("p_min_kpa", "p_max_kpa"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ParameterError(name, v, "a finite number [kPa]", where)
        if not self.p_min_kpa < self.p_max_kpa:
            raise ParameterError("p_max_kpa", self.p_max_kpa, f"> p_min_kpa = {self.p_min_kpa}", where)
        for name in ("p_rate_kpa_per_s", "p_step_kpa", "innovation_sigma", "innovation_floor_rad"):
            object.__setattr__(self, name, _positive(where, name, getattr(self, name)))
        object.__setattr__(self, "reinit_after_s", _positive(where, "reinit_after_s", self.reinit_after_s,
                                                              allow_zero=True))
        if self.frozen_window_s is not None:
            object.__setattr__(self, "frozen_window_s", _positive(where, "frozen_window_s", self.frozen_window_s))


class FrozenDetector:
    """Rows of successive readings that stay bit-identical while their stamps advance.

    update(t_s, rows (m, k)) → (m,) bool: True for a row whose value has not changed since a reading
    more than window_s [s] before t_s (None: never). NaN rows never count as unchanged.
    """

    def __init__(self, window_s: float | None) -> None:
        self.window_s = window_s
        self.reset()

    def reset(self) -> None:
        self._last: np.ndarray | None = None
        self._since = np.zeros(0)

    def update(self, t_s: float, rows: np.ndarray) -> np.ndarray:
        rows = np.asarray(rows, dtype=float)
        m = rows.shape[0]
        if self.window_s is None:
            return np.zeros(m, dtype=bool)
        if self._last is None or self._last.shape != rows.shape:
            same = np.zeros(m, dtype=bool)
            self._since = np.full(m, float(t_s))
        else:
            same = np.all(rows == self._last, axis=1)
            self._since = np.where(same, self._since, float(t_s))
        self._last = rows.copy()
        return same & (float(t_s) - self._since > self.window_s)


class FilteredJointEstimator:
    """Estimator machinery shared by the mocap and IMU estimators (see the module docstring).

    params: the arm; kalman: per-joint filter settings; max_outage_s [s]: longest time a joint (or a
    pressure channel) may go without a valid sample before update() raises SensorError — and the gap
    after which a sample restarts the filter instead of being predicted to (bounded work for any gap);
    degraded_after_s [s]: the estimate is flagged degraded while a joint's or channel's newest valid
    sample is older than this, or when something in this call was rejected; pressure_tau_s [s]:
    first-order low-pass time constant of the measured pressures (0: the latest reading as is);
    gates: the plausibility gates (SampleGates; None: defaults).
    Read-only: rejections (reason → count since reset, REJECTION_REASONS), data_age_s (age of the
    oldest per-joint / per-channel valid sample at the last update [s]).
    """

    sensor_name = "joint sensor"
    # Whether the innovation gate applies: the sensor measures the angles directly (mocap), so a healthy
    # sample is never farther than the gate from the prediction.
    innovation_gated = True

    def __init__(self, params: ArmParams, *, kalman: KalmanSettings | None = None, max_outage_s: float = 0.2,
                 degraded_after_s: float = 0.02, pressure_tau_s: float = 0.0,
                 gates: SampleGates | None = None) -> None:
        where = type(self).__name__
        self.params = params
        self.kalman_settings = kalman if kalman is not None else KalmanSettings()
        if not isinstance(self.kalman_settings, KalmanSettings):
            raise ParameterError("kalman", kalman, "a KalmanSettings", where)
        self.gates = gates if gates is not None else SampleGates()
        if not isinstance(self.gates, SampleGates):
            raise ParameterError("gates", gates, "a SampleGates", where)
        self.max_outage_s = _positive(where, "max_outage_s", max_outage_s)
        self.degraded_after_s = _positive(where, "degraded_after_s", degraded_after_s)
        if self.degraded_after_s > self.max_outage_s:
            raise ParameterError("degraded_after_s", degraded_after_s, f"<= max_outage_s = {max_outage_s}",
                                 where)
        self.pressure_tau_s = _positive(where, "pressure_tau_s", pressure_tau_s, allow_zero=True)
        self.n, self.np_ = params.n_joints, 2 * params.n_actuated
        self._kf = JointKalman(self.n, self.kalman_settings)
        self._joint_frozen = FrozenDetector(self.gates.frozen_window_s)
        self._p_frozen = FrozenDetector(self.gates.frozen_window_s)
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
        self._t_joint_valid = np.full(self.n, t)   # per joint: time of the newest sample that measured it
        self._t_joint_fused = -math.inf            # stamp of the newest joint-sensor reading fused
        self._reject_since: float | None = None    # first of the current run of innovation / model rejections
        self._p_kpa = p.copy()
        self._p_accepted = p.copy()                # per channel: the newest accepted raw value
        self._t_p_valid = np.full(self.np_, t)     # per channel: time of the newest valid value
        self._t_p_reading = t                      # newest pressure reading fused
        self._t_p_fused = -math.inf
        self._joint_frozen.reset()
        self._p_frozen.reset()
        self._rejections = dict.fromkeys(REJECTION_REASONS, 0)
        self._data_age_s = 0.0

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
                reason = self._fuse_pressure(reading, tr, t)
            elif self._is_joint_reading(reading):
                reason = self._fuse_joint(reading, tr, t)
            else:
                continue   # other sensors' readings are not ours: ignored
            if reason is not None:
                self._rejections[reason] += 1
                rejected = True
        self._t_last_update = t
        joint_age = t - float(self._t_joint_valid.min())
        p_age = t - float(self._t_p_valid.min()) if self.np_ else 0.0
        self._data_age_s = max(joint_age, p_age)
        self._check_outage(self.sensor_name, joint_age)
        self._check_outage("pressure", p_age)
        x, _ = self._kf.predicted(t)
        stale = joint_age > self.degraded_after_s or (self.np_ > 0 and p_age > self.degraded_after_s)
        return StateEstimate(t_s=t, q_rad=x[:, 0].copy(), v_rad_s=x[:, 1].copy(), p_kpa=self._p_kpa.copy(),
                             degraded=bool(rejected or stale))

    # ------------------------------------------------------------------ read-only views
    @property
    def filter_time_s(self) -> float:
        """Time [s] of the newest fused joint-sensor sample (the filter's own time)."""
        return self._kf.t_s

    @property
    def rejections(self) -> Mapping[str, int]:
        """Rejected readings per reason since reset (REJECTION_REASONS), read-only."""
        return MappingProxyType(self._rejections)

    @property
    def data_age_s(self) -> float:
        """Age [s] of the oldest per-joint / per-channel valid sample at the last update."""
        return self._data_age_s

    def covariance(self) -> np.ndarray:
        """(n, k, k) filter covariances at the filter time (copy)."""
        return self._kf.P.copy()

    # ------------------------------------------------------------------ for subclasses
    def _is_joint_reading(self, reading: Reading) -> bool:
        raise NotImplementedError

    def _rows(self, reading: Reading) -> np.ndarray:
        """The reading's raw values (m, k) (validated shape), one row per frozen-detection unit."""
        raise NotImplementedError

    def _measure(self, reading: Reading, x_prior: np.ndarray, frozen: np.ndarray,
                 at_rest: bool) -> Measurement | str:
        """Joint-angle measurements from one reading, or the rejection reason; x_prior (n, k) the
        filter's prediction [q, v(, a)] per joint at the reading's time (at_rest: after a gap, held
        angles and zero rates); frozen (m,) the rows of _rows found frozen."""
        raise NotImplementedError

    def _correct(self, meas: Measurement, mask: np.ndarray) -> None:
        """Fuse meas where mask (n,) into the filter (already predicted to the reading's time)."""
        self._kf.correct(meas.z_rad, meas.r_rad2, mask)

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

    def _fuse_joint(self, reading: Reading, tr: float, t: float) -> str | None:
        """Fuse one joint-sensor reading; None when fused completely, else the rejection reason."""
        kf, gates = self._kf, self.gates
        if not math.isfinite(tr) or tr > t:
            return "time"
        if tr <= kf.t_s:
            return "duplicate" if tr == self._t_joint_fused else "stale"
        frozen = self._joint_frozen.update(tr, self._rows(reading))
        if tr - kf.t_s > self.max_outage_s:   # never predict across a gap (the pneumatic model steps 1 ms)
            return self._restart(reading, tr, frozen, "gap")
        x_prior, p_prior = kf.predicted(tr)
        meas = self._measure(reading, x_prior, frozen, False)
        if meas == "model" and self._rejected_for_long(tr):   # the prediction is what is wrong
            return self._restart(reading, tr, frozen, "reinit")
        if isinstance(meas, str):
            return meas
        if not meas.mask.any():
            return "invalid"
        bad = np.zeros(self.n, dtype=bool)
        if self.innovation_gated:
            bound = np.maximum(gates.innovation_sigma * np.sqrt(p_prior[:, 0, 0] + meas.r_rad2),
                               gates.innovation_floor_rad)
            bad = meas.mask & ~(np.abs(meas.z_rad - x_prior[:, 0]) <= bound)
        if bad.any() and not self._rejected_for_long(tr):
            return "innovation"
        kf.t_s, kf.x, kf.P = float(tr), x_prior, p_prior
        self._correct(meas, meas.mask & ~bad)
        self._t_joint_valid[meas.mask] = tr
        self._t_joint_fused, self._reject_since = tr, None
        if bad.any():
            kf.set_joints(bad, meas.z_rad, meas.r_rad2)
            return "reinit"
        return None if meas.complete and meas.mask.all() else meas.incomplete

    def _rejected_for_long(self, tr: float) -> bool:
        """Note an 'innovation' / 'model' rejection at tr [s]; True once such rejections, with no fused
        sample between them, have lasted reinit_after_s."""
        if self._reject_since is None:
            self._reject_since = tr
        return tr - self._reject_since >= self.gates.reinit_after_s

    def _restart(self, reading: Reading, tr: float, frozen: np.ndarray, reason: str) -> str:
        """Restart the filter at tr [s] from the reading measured at rest from the held angles (after a gap,
        or a prediction the readings disagree with for too long); returns reason, or the measurement's
        rejection reason."""
        kf = self._kf
        held = kf.x.copy()
        held[:, 1:] = 0.0
        meas = self._measure(reading, held, frozen, True)
        if isinstance(meas, str):
            return meas
        if not meas.mask.any():
            return "invalid"
        q_var = np.where(meas.mask, meas.r_rad2, self.gates.innovation_floor_rad**2)
        kf.restart(tr, np.where(meas.mask, meas.z_rad, held[:, 0]), q_var)
        self._t_joint_valid[meas.mask] = tr
        self._t_joint_fused, self._reject_since = tr, None
        return reason

    def _fuse_pressure(self, reading: PressureReading, tr: float, t: float) -> str | None:
        """Fuse one pressure reading channel by channel; None when every channel was accepted."""
        if not math.isfinite(tr) or tr > t:
            return "time"
        if tr == self._t_p_fused:
            return "duplicate"
        if tr < self._t_p_reading:
            return "stale"
        p = np.asarray(reading.p_kpa, dtype=float).reshape(-1)
        if p.shape != (self.np_,):
            raise ShapeError("PressureReading.p_kpa", np.shape(reading.p_kpa), (self.np_,))
        g = self.gates
        finite = np.isfinite(p)
        in_range = finite & (p >= g.p_min_kpa) & (p <= g.p_max_kpa)
        step = np.abs(np.where(in_range, p, 0.0) - self._p_accepted)
        in_rate = in_range & (step <= g.p_rate_kpa_per_s * (tr - self._t_p_valid) + g.p_step_kpa)
        frozen = self._p_frozen.update(tr, p[:, None])
        ok = in_rate & ~frozen
        if np.count_nonzero(ok) == ok.size:     # every channel accepted (the usual case): whole arrays
            if self.pressure_tau_s > 0.0:
                w = 1.0 - np.exp(-(tr - self._t_p_valid) / self.pressure_tau_s)
                self._p_kpa += w * (p - self._p_kpa)
            else:
                self._p_kpa[:] = p
            self._p_accepted[:] = p
            self._t_p_valid[:] = tr
            self._t_p_reading = self._t_p_fused = tr
            return None
        if self.pressure_tau_s > 0.0:
            w = 1.0 - np.exp(-(tr - self._t_p_valid) / self.pressure_tau_s)
            self._p_kpa[ok] += w[ok] * (p[ok] - self._p_kpa[ok])
        else:
            self._p_kpa[ok] = p[ok]
        self._p_accepted[ok] = p[ok]
        self._t_p_valid[ok] = tr
        self._t_p_reading = self._t_p_fused = tr
        for reason, passed in (("nonfinite", finite), ("range", in_range), ("rate", in_rate), ("frozen", ok)):
            if not passed.all():
                return reason
        return None


def _reading_time(reading: Reading) -> float:
    """The reading's time [s]; NaN when missing or not a number."""
    try:
        return float(reading.t_s)
    except (TypeError, ValueError, AttributeError):
        return math.nan


def _sort_key(reading: Reading) -> float:
    t = _reading_time(reading)
    return t if math.isfinite(t) else -math.inf   # unusable times first; they are rejected anyway


__all__ = ["REJECTION_REASONS", "FilteredJointEstimator", "FrozenDetector", "JointKalman", "KalmanSettings",
           "Measurement", "SampleGates"]
