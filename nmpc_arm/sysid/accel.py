"""The accelerometers of a one-joint arm (the grub) as a measurement for identification.

Two perpendicular accelerometers on the link read the specific force of their mounting point along the
sensor frame's x, y axes; for one revolute joint on a fixed base it is exactly

    f(q, q̇, q̈) = A·[cos q, sin q] + b + m_a·q̈ + m_v·q̇²          (2,) [m/s²]

(gravity, tangential and centripetal parts; A (2, 2), b, m_a, m_v (2,) from five evaluations of
GrubImuEstimator.specific_force, i.e. from the geometry only). `AccelModel` is that map, `AccelLog` the
readings resampled to an ExperimentLog's sample times.

Why the joint fit uses it (docs/sysid.md "Beyond the presets"): the grub's common parameter scale is
fixed only by the small inertial torque I·q̈, and the angle the kinematic smoother (loop.accel_angles)
makes of the readings carries a noise-driven, trajectory-dependent error of 0.04° RMS that moved the
scale by up to +7 % (120 s, a random plant). Compared as readings (output error on f, with the sensor's
own white noise) the inertial torque is measured directly (r·q̈ is the tangential reading). Its
weakness is the other side of the same coin: r·q̈ is γ·ΔP/I to first order, so pressure noise in the
inputs of the simulation (errors in variables, 0.08–0.1 kPa RMS left after pressure.smooth_pressure)
appears in the simulated reading through a gain that grows with the scale, and the plain least-squares
fit shrinks the scale to shed it. Above the joint's fast pole (≈ 40 Hz) that noise passes straight through, below it
is attenuated ∝ ω²; the fit therefore compares both signals through the same zero-phase low-pass
(`lowpass`, ACCEL_CUTOFF_HZ), where the scale is still well seen (inertial against damping torque,
I·ω/k_d ≈ 0.2 at 10 Hz). Measured (two random grubs, 40 s, worst joint parameter): unfiltered −2.56 /
+2.08 %, 5 Hz +0.50 / −1.73 %, 10 Hz +1.62 / +1.59 %, 20 Hz +1.43 / +3.02 %: a modest effect.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.signal import butter, sosfiltfilt

from ..errors import NonFiniteError, ParameterError, ShapeError
from ..params import ArmParams

ACCEL_CUTOFF_HZ = 10.0   # zero-phase low-pass of the accelerometer output error [Hz] (module docstring)
LOWPASS_ORDER = 4        # Butterworth order (applied forward and backward: 8 in effect, no phase)


@dataclass(frozen=True)
class AccelModel:
    """f(q, q̇, q̈) = a_mat·[cos q, sin q] + b + m_a·q̈ + m_v·q̇² [m/s²]: a_mat (2, 2), b, m_a, m_v (2,)."""

    a_mat: np.ndarray
    b: np.ndarray
    m_a: np.ndarray
    m_v: np.ndarray

    @classmethod
    def of_arm(cls, params: ArmParams, frame: str = "link1",
               sensor_position_m: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> AccelModel:
        """The exact map of a one-joint arm's accelerometers at sensor_position_m [m] in `frame`."""
        from ..estimation.imu import GrubImuEstimator

        imu = GrubImuEstimator(params, process_model="kinematic", frame=frame, sensor_position_m=sensor_position_m)
        h0, h90, h180 = (imu.specific_force(q) for q in (0.0, 0.5 * math.pi, math.pi))
        b = 0.5 * (h0 + h180)
        return cls(np.column_stack([0.5 * (h0 - h180), h90 - b]), b, imu.specific_force(0.0, 0.0, 1.0) - h0,
                   imu.specific_force(0.0, 1.0, 0.0) - h0)

    def predict(self, q_rad: np.ndarray, v_rad_s: np.ndarray, a_rad_s2: np.ndarray) -> np.ndarray:
        """Readings (N, 2) [m/s²] at angles, rates, accelerations (N,) [rad, rad/s, rad/s²]."""
        q, v, a = (np.asarray(x, dtype=float).reshape(-1) for x in (q_rad, v_rad_s, a_rad_s2))
        return (np.column_stack([np.cos(q), np.sin(q)]) @ self.a_mat.T + self.b + np.outer(a, self.m_a)
                + np.outer(v * v, self.m_v))


@dataclass(frozen=True)
class AccelLog:
    """Accelerometer readings of joint `joint` at an ExperimentLog's sample times: f_m_s2 (N, 2) [m/s²]
    (resampled, e.g. linearly interpolated from the raw stream: the fit low-passes them far below the
    stream's rate), model: their AccelModel, noise_m_s2: the std of one reading per axis [m/s²] (> 0)."""

    joint: int
    f_m_s2: np.ndarray
    model: AccelModel
    noise_m_s2: float

    def __post_init__(self) -> None:
        f = np.array(self.f_m_s2, dtype=float)
        if f.ndim != 2 or f.shape[1] != 2:
            raise ShapeError("f_m_s2", f.shape, "(N, 2)")
        if not np.all(np.isfinite(f)):
            raise NonFiniteError("f_m_s2", f"{int((~np.isfinite(f)).sum())} non-finite entries")
        if not (math.isfinite(self.noise_m_s2) and self.noise_m_s2 > 0.0):
            raise ParameterError("noise_m_s2", self.noise_m_s2, "finite and > 0", "AccelLog")
        f.setflags(write=False)
        object.__setattr__(self, "f_m_s2", f)


def lowpass(x: np.ndarray, dt_s: float, cutoff_hz: float = ACCEL_CUTOFF_HZ) -> np.ndarray:
    """Zero-phase Butterworth low-pass of x (N, ...) along axis 0, sampled every dt_s [s]."""
    nyquist = 0.5 / dt_s
    if not (0.0 < cutoff_hz < nyquist):
        raise ParameterError("cutoff_hz", cutoff_hz, f"in (0, {nyquist:.6g}) Hz (the Nyquist rate)", "lowpass")
    sos = butter(LOWPASS_ORDER, cutoff_hz, fs=1.0 / dt_s, output="sos")
    return sosfiltfilt(sos, np.asarray(x, dtype=float), axis=0)


__all__ = ["ACCEL_CUTOFF_HZ", "AccelLog", "AccelModel", "lowpass"]
