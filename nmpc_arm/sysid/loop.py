"""Identification experiments played through the real loop (nmpc_arm.runner), fitted on what a lab logs.

ScheduleController plays an excitation (N, 2·na) [kPa] open loop as a Controller (every command through
CommandLimits.enforce); run_loop runs it with runner.run_closed_loop on the true arm with the simulated
sensors (noise, latency, dropouts as configured) and an estimator; experiment_from_runlog turns the
RunLog into an ExperimentLog from the lab's signals only:

- pd: the commands the controller returned (u_cmd_kpa), held over each tick (command_delay 'none');
- p: the raw pressure stream (pressure_t_s, pressure_kpa) linearly interpolated to the tick times
  ('stream'), or the latest reading delivered by each tick (p_meas_kpa, 'tick');
- q: 'raw' — per-sample angles from the raw sensor streams at their sampling times, interpolated to
  the ticks: motion capture by MocapEstimator.fit_angles on every mocap_quat_xyzw row (joints a sample
  cannot observe, e.g. after a dropout, are interpolated from the neighbouring samples);
  accelerometers by GrubImuEstimator.angle_from_accel (atan2 of the gravity direction), with the
  tangential/centripetal part removed using q̇, q̈ differentiated (Savitzky–Golay) from the angles
  themselves, iterated — kinematics only, no dynamic parameters. 'estimate' — the estimator's q_est_rad
  (Kalman-filtered, with the mocap latency: lag biases the fit; kept for comparison).
"""

from __future__ import annotations

import math

import numpy as np

from ..control.base import CommandLimits
from ..errors import ParameterError, ShapeError
from ..estimation import default_estimator
from ..params import ArmParams
from ..signals import ControlStep, StateEstimate
from .accel import AccelLog, AccelModel
from .data import ExperimentLog, InsufficientExcitationError

ANGLE_SOURCES = ("raw", "estimate")
PRESSURE_SOURCES = ("stream", "tick")
JERK_DENSITY = 1.0e4   # accelerometer smoother: white-jerk spectral density [rad²/s⁵] (tuned in docs/sysid.md)


class ScheduleController:
    """Open-loop schedule: pd_kpa[k] (N, 2·na) [kPa] at the k-th tick after reset (k = round((t − t0)/dt_s),
    the last row held after the end), through CommandLimits.enforce (slew-limited from the command in force)."""

    def __init__(self, params: ArmParams, pd_kpa: np.ndarray, *, dt_s: float = 1.0 / 300.0,
                 name: str = "sysid-schedule") -> None:
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise ParameterError("dt_s", dt_s, "finite and > 0", "ScheduleController")
        self.params, self.name, self.dt_s = params, name, float(dt_s)
        self.limits = CommandLimits.of(params, self.dt_s)
        pd = np.array(pd_kpa, dtype=float)
        nb = self.limits.p_min_kpa.size
        if pd.ndim != 2 or pd.shape[1] != nb or pd.shape[0] < 1:
            raise ShapeError("pd_kpa", pd.shape, f"(N, {nb})")
        self.pd_kpa = pd
        self._t0 = 0.0
        self._u_prev: np.ndarray | None = None

    def reset(self, estimate: StateEstimate, u_prev_kpa: np.ndarray | None = None) -> None:
        self._t0 = float(estimate.t_s)
        self._u_prev = None if u_prev_kpa is None else np.array(u_prev_kpa, dtype=float)

    def step(self, t_s: float, estimate: StateEstimate, goal_rad: np.ndarray) -> ControlStep:
        k = min(max(int(round((t_s - self._t0) / self.dt_s)), 0), len(self.pd_kpa) - 1)
        out, changed = self.limits.enforce(self.pd_kpa[k], self._u_prev)
        self._u_prev = out
        return ControlStep(out, status="ok", info={"clipped": changed, "schedule_index": k})


def sensors_without_noise(sensors):
    """The same SensorConfig with every noise std and the mocap dropout set to 0 (latency kept)."""
    from dataclasses import replace

    return replace(
        sensors,
        pressure=None if sensors.pressure is None else replace(sensors.pressure, noise_kpa=0.0),
        mocap=None if sensors.mocap is None else replace(sensors.mocap, noise_rad=0.0, dropout_prob=0.0),
        accel=None if sensors.accel is None else replace(sensors.accel, noise_m_s2=0.0),
    )


def run_loop(params: ArmParams, pd_kpa: np.ndarray, dt_s: float = 1.0 / 300.0, *, seed: int = 0,
             sensors=None, plant_config=None, estimator=None):
    """Play pd_kpa (N, 2·na) [kPa], one row per tick of dt_s [s], through runner.run_closed_loop on the true
    arm `params` with `sensors` (None: default_sensor_config) and `estimator` (None: the default estimator
    of these sensors that needs no dynamic parameters, estimation.default_estimator(kinematic=True)).
    Returns the RunLog (N ticks)."""
    from ..plant import PlantConfig
    from ..runner import GoalSchedule, RunConfig, run_closed_loop
    from ..sensors import default_sensor_config

    sensors = default_sensor_config(params) if sensors is None else sensors
    ctrl = ScheduleController(params, pd_kpa, dt_s=dt_s)
    est = default_estimator(params, sensors, kinematic=True) if estimator is None else estimator
    goal = GoalSchedule.constant(np.zeros(params.n_actuated))
    config = RunConfig(duration_s=len(ctrl.pd_kpa) * dt_s, plant=plant_config or PlantConfig(), sensors=sensors,
                       progress=False)
    return run_closed_loop(params, ctrl, goal, config, estimator=est, seed=seed)


def _interp_columns(t_out: np.ndarray, t_in: np.ndarray, values: np.ndarray, what: str) -> np.ndarray:
    """Each column of values (M, c) at t_in, linearly interpolated to t_out over its finite entries."""
    out = np.empty((len(t_out), values.shape[1]))
    for c in range(values.shape[1]):
        ok = np.isfinite(values[:, c])
        if ok.sum() < 2:
            raise InsufficientExcitationError(f"{what} column {c}", int(ok.sum()), 2, "valid samples")
        out[:, c] = np.interp(t_out, t_in[ok], values[ok, c])
    return out


def mocap_angles(params: ArmParams, run) -> tuple[np.ndarray, np.ndarray]:
    """(t_s (M,), q_rad (M, n)) fitted per raw mocap sample (MocapEstimator.fit_angles, warm-started from
    the previous sample); NaN for joints a sample cannot observe or for a rejected sample."""
    from ..estimation.mocap import MocapEstimator

    frames = tuple(str(f) for f in run["mocap_frames"])
    fitter = MocapEstimator(params, frames=frames)
    quat, valid = np.asarray(run["mocap_quat_xyzw"]), np.asarray(run["mocap_valid"], dtype=bool)
    q_prev = np.asarray(run["q_est_rad"][0], dtype=float)
    out = np.full((len(quat), params.n_joints), np.nan)
    for k in range(len(quat)):
        if not valid[k].any():
            continue
        fit = fitter.fit_angles(quat[k], q_prev, valid[k])
        if float(fit.residual_rad.max()) > fitter.max_residual_rad:
            continue
        q = np.where(fit.observable, fit.q_rad, np.nan)
        out[k] = q
        q_prev = np.where(fit.observable, fit.q_rad, q_prev)
    return np.asarray(run["mocap_t_s"], dtype=float), out


def accel_angles(params: ArmParams, run, *, frame: str = "link1",
                 sensor_position_m: tuple[float, float, float] = (0.0, 0.0, 0.0), accel_noise_m_s2: float = 0.05,
                 jerk_density: float = JERK_DENSITY) -> tuple[np.ndarray, np.ndarray]:
    """(t_s (M,), q_rad (M, 1)) of a one-joint arm at each raw accelerometer reading, by a kinematic
    Rauch–Tung–Striebel smoother (extended Kalman forward pass, then the backward pass: no lag).

    State [q, q̇, q̈], white jerk of spectral density jerk_density [rad²/s⁵] (no dynamic parameters).
    Measurement (2,): the full specific force of the mounting point, f = A·[cos q, sin q] + b + m_a·q̈
    + m_v·q̇² (gravity, tangential and centripetal parts; A, b, m_a, m_v from
    GrubImuEstimator.specific_force, i.e. from the geometry), variance accel_noise_m_s2² [m/s²]² per axis.
    (The closed-form gravity angle alone, atan2, is off by up to ~50° on the grub: r·q̈ exceeds g.)
    """
    from ..estimation.imu import GrubImuEstimator

    imu = GrubImuEstimator(params, process_model="kinematic", frame=frame, sensor_position_m=sensor_position_m)
    t, f = np.asarray(run["accel_t_s"], dtype=float), np.asarray(run["accel_m_s2"], dtype=float)
    if len(t) < 10:
        raise InsufficientExcitationError("accelerometer stream", len(t), 10, "readings")
    sensor = AccelModel.of_arm(params, frame, sensor_position_m)
    a_mat, b, m_a, m_v = sensor.a_mat, sensor.b, sensor.m_a, sensor.m_v
    r = accel_noise_m_s2**2 * np.eye(2)
    m = len(t)
    xs_f, ps_f = np.empty((m, 3)), np.empty((m, 3, 3))
    xs_p, ps_p, fs = np.empty((m, 3)), np.empty((m, 3, 3)), np.empty((m, 3, 3))
    q0, _ = imu.angle_from_accel(f[0], q_near_rad=float(run["q_est_rad"][0, 0])) if np.all(np.isfinite(f[0])) \
        else (float(run["q_est_rad"][0, 0]), 1.0)
    x, cov = np.array([q0, 0.0, 0.0]), np.diag([0.05**2, 0.5**2, 50.0**2])
    t_prev = t[0]
    for k in range(m):
        h = t[k] - t_prev
        t_prev = t[k]
        fk = np.array([[1.0, h, 0.5 * h * h], [0.0, 1.0, h], [0.0, 0.0, 1.0]])
        qk = jerk_density * np.array([[h**5 / 20, h**4 / 8, h**3 / 6], [h**4 / 8, h**3 / 3, h**2 / 2],
                                      [h**3 / 6, h**2 / 2, h]])
        x, cov = fk @ x, fk @ cov @ fk.T + qk
        fs[k], xs_p[k], ps_p[k] = fk, x, cov
        if np.all(np.isfinite(f[k])):
            c, s_ = math.cos(x[0]), math.sin(x[0])
            pred = a_mat @ np.array([c, s_]) + b + m_a * x[2] + m_v * x[1] ** 2
            jac = np.column_stack([a_mat @ np.array([-s_, c]), 2.0 * m_v * x[1], m_a])
            s_mat = jac @ cov @ jac.T + r
            gain = np.linalg.solve(s_mat, jac @ cov).T
            x = x + gain @ (f[k] - pred)
            ikh = np.eye(3) - gain @ jac
            cov = ikh @ cov @ ikh.T + gain @ r @ gain.T
        xs_f[k], ps_f[k] = x, cov
    xs = xs_f.copy()
    for k in range(m - 2, -1, -1):
        c_gain = np.linalg.solve(ps_p[k + 1], fs[k + 1] @ ps_f[k]).T
        xs[k] = xs_f[k] + c_gain @ (xs[k + 1] - xs_p[k + 1])
    return t, xs[:, :1]


def experiment_from_runlog(params: ArmParams, run, *, angles: str = "raw", pressures: str = "stream",
                           accel_frame: str = "link1",
                           accel_position_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
                           accel_noise_m_s2: float = 0.05) -> ExperimentLog:
    """ExperimentLog at the run's ticks from its lab signals (module docstring): commands u_cmd_kpa,
    pressures by `pressures` ('stream' or 'tick'), angles by `angles` ('raw' or 'estimate'); params: the
    arm's geometry (kinematics only; accel_frame, accel_position_m: where the accelerometers sit,
    accel_noise_m_s2: their noise std [m/s²], for the smoother)."""
    if angles not in ANGLE_SOURCES:
        raise ParameterError("angles", angles, f"one of {ANGLE_SOURCES}", "experiment_from_runlog")
    if pressures not in PRESSURE_SOURCES:
        raise ParameterError("pressures", pressures, f"one of {PRESSURE_SOURCES}", "experiment_from_runlog")
    t = np.asarray(run["t_s"], dtype=float)
    pd = np.asarray(run["u_cmd_kpa"], dtype=float)
    if pressures == "stream":
        p = _interp_columns(t, np.asarray(run["pressure_t_s"], float), np.asarray(run["pressure_kpa"], float),
                            "pressure stream")
    else:
        p = _interp_columns(t, t, np.asarray(run["p_meas_kpa"], float), "p_meas_kpa")
    accel = None
    if angles == "estimate":
        q = np.asarray(run["q_est_rad"], dtype=float)
    elif len(run["mocap_t_s"]):
        q = _interp_columns(t, *mocap_angles(params, run), "mocap angles")
    elif len(run["accel_t_s"]):
        q = _interp_columns(t, *accel_angles(params, run, frame=accel_frame, sensor_position_m=accel_position_m,
                                                accel_noise_m_s2=accel_noise_m_s2),
                            "accelerometer angles")
        f = _interp_columns(t, np.asarray(run["accel_t_s"], float), np.asarray(run["accel_m_s2"], float),
                            "accelerometer stream")
        accel = AccelLog(0, f, AccelModel.of_arm(params, accel_frame, accel_position_m), accel_noise_m_s2)
    else:
        raise InsufficientExcitationError("joint angles", 0, 1, "the run has neither motion-capture nor "
                                          "accelerometer readings")
    return ExperimentLog(t - t[0], q, p, pd, accel)


__all__ = ["ANGLE_SOURCES", "PRESSURE_SOURCES", "ScheduleController", "accel_angles",
           "experiment_from_runlog", "mocap_angles", "run_loop", "sensors_without_noise"]
