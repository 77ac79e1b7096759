"""The grub's joint angle from two perpendicular accelerometers on its distal link (the paper:
"the joint angle can be estimated from the measurements of two perpendicular accelerometers measuring
the direction of gravity"), smoothed by a Kalman filter for angle and velocity.

Measurement model (any base orientation and gravity, via Pinocchio): the sensor reads the specific
force along the x and y axes of its frame (link frame 'link1' shifted by sensor_position_m),
``f(q, v, a) = S·(a_sensor(q, v, a) − R_sensor(q)ᵀ·g)``. For one revolute joint the gravity part is
exactly ``A·[cos q, sin q] + b`` (R_sensor = R_base·Rz(q)·R_fixed), and the motion part (tangential
α × r and centripetal −ω²·r in the link's own frame) does not depend on q. So the angle follows in
closed form, ``(cos q, sin q) ∝ A⁻¹·(f − b − f_motion(v, a))``, with A, b taken from three Pinocchio
forward-kinematics evaluations.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from ..errors import ParameterError, ShapeError
from ..params import ArmParams
from ..signals import AccelReading, Reading
from .kalman import FilteredJointEstimator, KalmanSettings, Measurement

IMU_FRAME = "imu"


class GrubImuEstimator(FilteredJointEstimator):
    """Estimator of a one-joint arm from AccelReading (and PressureReading).

    params: a one-joint arm; frame: the link frame carrying the accelerometers (its x, y axes are the
    sensing axes); sensor_position_m: sensor position in that frame [m] (3,), used to remove the
    tangential and centripetal acceleration predicted from the filter's velocity (and acceleration
    with the 'ca' model) when compensate_motion is True (off by default: a noisy velocity estimate feeds
    back through the centripetal term); accel_noise_m_s2: std of each accelerometer
    [m/s²] (sets the angle measurement variance σ²/|∂f/∂q|²); max_gravity_mismatch: a sample whose
    gravity part differs in magnitude from |g| by more than this fraction is rejected (a shock, a
    broken sensor). kalman, max_outage_s, degraded_after_s, pressure_tau_s: see FilteredJointEstimator.
    Raises ParameterError when the accelerometers cannot see the angle (gravity along the joint axis).
    """

    sensor_name = "accelerometer"

    def __init__(self, params: ArmParams, *, frame: str = "link1",
                 sensor_position_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 compensate_motion: bool = False, accel_noise_m_s2: float = 0.05,
                 kalman: KalmanSettings | None = None, max_outage_s: float = 0.2,
                 degraded_after_s: float = 0.02, pressure_tau_s: float = 0.0,
                 max_gravity_mismatch: float = 0.5) -> None:
        where = "GrubImuEstimator"
        if params.n_joints != 1:
            raise ParameterError("params", f"{params.name} with {params.n_joints} joints", "a one-joint arm",
                                 where)
        model = params.build_model()
        if not model.existFrame(frame):
            raise ParameterError("frame", frame, "a frame of the model (e.g. 'link1')", where)
        pos = np.asarray(sensor_position_m, dtype=float).reshape(-1)
        if pos.shape != (3,) or not np.all(np.isfinite(pos)):
            raise ParameterError("sensor_position_m", sensor_position_m, "3 finite numbers [m]", where)
        for name, v in (("accel_noise_m_s2", accel_noise_m_s2),
                        ("max_gravity_mismatch", max_gravity_mismatch)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0.0):
                raise ParameterError(name, v, "> 0 and finite", where)
        parent = model.frames[model.getFrameId(frame)]
        model.addFrame(pin.Frame(IMU_FRAME, parent.parentJoint, parent.placement * pin.SE3(np.eye(3), pos),
                                 pin.FrameType.OP_FRAME))
        self.model, self.data = model, model.createData()
        self._fid = model.getFrameId(IMU_FRAME)
        self.frame, self.sensor_position_m = frame, tuple(float(c) for c in pos)
        self.compensate_motion = bool(compensate_motion)
        self.accel_noise_m_s2 = float(accel_noise_m_s2)
        self.max_gravity_mismatch = float(max_gravity_mismatch)
        super().__init__(params, kalman=kalman, max_outage_s=max_outage_s, degraded_after_s=degraded_after_s,
                         pressure_tau_s=pressure_tau_s)
        h0, h90, h180 = (self.specific_force(q) for q in (0.0, 0.5 * math.pi, math.pi))
        self._b = 0.5 * (h0 + h180)
        self._A = np.column_stack([0.5 * (h0 - h180), h90 - self._b])
        self._g = float(np.linalg.norm(model.gravity.linear))
        sv = np.linalg.svd(self._A, compute_uv=False)
        if self._g == 0.0 or sv[-1] < 1e-6 * self._g:
            raise ParameterError(
                "gravity_m_s2 / base_rpy_rad", (params.gravity_m_s2, params.base_rpy_rad),
                "gravity with a component perpendicular to the joint axis, seen by both accelerometers "
                f"(singular values of the gravity map: {sv.tolist()} m/s²)", where,
            )
        self._A_inv = np.linalg.inv(self._A)

    # ------------------------------------------------------------------ measurement model
    def specific_force(self, q_rad: float, v_rad_s: float = 0.0, a_rad_s2: float = 0.0) -> np.ndarray:
        """Specific force (2,) [m/s²] along the sensor's x, y axes at angle q, rate v, acceleration a."""
        q, v, a = (np.array([float(x)]) for x in (q_rad, v_rad_s, a_rad_s2))
        pin.forwardKinematics(self.model, self.data, q, v, a)
        pin.updateFramePlacements(self.model, self.data)
        acc = pin.getFrameClassicalAcceleration(self.model, self.data, self._fid,
                                                pin.ReferenceFrame.LOCAL).linear
        rot = self.data.oMf[self._fid].rotation
        return (acc - rot.T @ self.model.gravity.linear)[:2].copy()

    def angle_from_accel(self, accel_m_s2: np.ndarray, v_rad_s: float = 0.0, a_rad_s2: float = 0.0,
                         q_near_rad: float = 0.0) -> tuple[float, float]:
        """(angle [rad], gravity-magnitude ratio) from a reading (2,) [m/s²] at rate v, acceleration a.

        The angle is the 2π-equivalent nearest to q_near_rad; the ratio is 1 for a reading that
        contains exactly |g| of gravity (after removing the motion part).
        """
        f = np.asarray(accel_m_s2, dtype=float).reshape(-1)
        if f.shape != (2,):
            raise ShapeError("accel_m_s2", np.shape(accel_m_s2), (2,))
        motion = 0.0
        if v_rad_s or a_rad_s2:   # q-independent in the link frame: evaluate at q = 0
            motion = self.specific_force(0.0, v_rad_s, a_rad_s2) - self.specific_force(0.0)
        cs = self._A_inv @ (f - self._b - motion)
        q = math.atan2(cs[1], cs[0])
        q = q_near_rad + (q - q_near_rad + math.pi) % (2.0 * math.pi) - math.pi
        return q, float(np.linalg.norm(cs))

    # ------------------------------------------------------------------ estimator hooks
    def _is_joint_reading(self, reading: Reading) -> bool:
        return isinstance(reading, AccelReading)

    def _measure(self, reading: AccelReading, x_prior: np.ndarray) -> Measurement | None:
        f = np.asarray(reading.accel_m_s2, dtype=float).reshape(-1)
        if f.shape != (2,):
            raise ShapeError("AccelReading.accel_m_s2", np.shape(reading.accel_m_s2), (2,))
        if not np.all(np.isfinite(f)):
            return None
        v = float(x_prior[0, 1]) if self.compensate_motion else 0.0
        a = float(x_prior[0, 2]) if self.compensate_motion and x_prior.shape[1] > 2 else 0.0
        q, ratio = self.angle_from_accel(f, v, a, float(x_prior[0, 0]))
        if abs(ratio - 1.0) > self.max_gravity_mismatch:
            return None
        slope = self._A @ np.array([-math.sin(q), math.cos(q)])   # ∂f/∂q [m/s² per rad]
        r = self.accel_noise_m_s2**2 / max(float(slope @ slope), 1e-300)
        return Measurement(z_rad=np.array([q]), r_rad2=np.array([r]), mask=np.array([True]))


__all__ = ["GrubImuEstimator", "IMU_FRAME"]
