"""Sensors: mocap quaternions vs scipy rotations, noise/dropout statistics, latency, accelerometer physics."""

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
import pytest
from scipy.spatial.transform import Rotation

from nmpc_arm.errors import ParameterError
from nmpc_arm.params import grub, king_louie_arm
from nmpc_arm.sensors import (
    AccelConfig,
    MocapConfig,
    PressureSensorConfig,
    SensorConfig,
    Sensors,
    default_sensor_config,
)
from nmpc_arm.signals import AccelReading, MocapReading, PressureReading

DT = 1.0 / 1200.0


@dataclass
class FakePlant:
    """The part of Plant the sensors read: t_s, q, v, p, acceleration()."""

    t_s: float
    q: np.ndarray
    v: np.ndarray
    p: np.ndarray
    a: np.ndarray

    def acceleration(self):
        return self.a


def _readings(sensors, plant, kind, steps):
    out = []
    for k in range(steps):
        plant.t_s = k * DT
        out += [(d, r) for d, r in sensors.sample(plant) if isinstance(r, kind)]
    return out


def _arm_plant(q):
    return FakePlant(0.0, np.asarray(q, float), np.zeros(6), np.full(10, 40.0), np.zeros(6))


def test_noise_free_mocap_matches_pinocchio_rotations_via_scipy():
    params = king_louie_arm()
    q = np.radians([5, 40, -20, 30, 60, -25])
    cfg = SensorConfig(pressure=None, mocap=MocapConfig(noise_rad=0.0, latency_s=0.0, dropout_prob=0.0))
    ((deliver, reading),) = _readings(Sensors(params, cfg, DT), _arm_plant(q), MocapReading, 1)
    model = params.build_model()
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    assert reading.frames == ("link1", "link4", "link5", "link6") and deliver == 0.0
    for name, quat in zip(reading.frames, reading.quat_xyzw, strict=True):
        rot = Rotation.from_quat(quat).as_matrix()  # scipy's (x, y, z, w) convention
        assert np.max(np.abs(rot - data.oMf[model.getFrameId(name)].rotation)) < 1e-12
        assert np.linalg.norm(quat) == pytest.approx(1.0, abs=1e-12)


def test_mocap_rates_noise_dropouts_and_latency():
    params = king_louie_arm()
    sigma, drop, lat = 0.01, 0.2, 0.01
    cfg = SensorConfig(pressure=None, mocap=MocapConfig(noise_rad=sigma, latency_s=lat, dropout_prob=drop))
    q = np.radians([0, 30, 10, 0, 45, 10])
    got = _readings(Sensors(params, cfg, DT, seed=3), _arm_plant(q), MocapReading, 4 * 1500)
    assert len(got) == 1500  # 300 Hz for 5 s on the 1.2 kHz grid
    times = np.array([r.t_s for _, r in got])
    assert np.allclose(np.diff(times), 1.0 / 300.0, atol=1e-12)
    assert np.allclose([d for d, _ in got], times + lat, atol=1e-15)
    valid = np.array([r.valid for _, r in got])
    quats = np.array([r.quat_xyzw for _, r in got])
    n = valid.size
    assert abs((~valid).mean() - drop) < 4 * math.sqrt(drop * (1 - drop) / n)  # binomial, 4 sigma
    assert np.all(np.isnan(quats[~valid])) and np.all(np.isfinite(quats[valid]))
    model = params.build_model()
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    r_true = data.oMf[model.getFrameId("link5")].rotation
    ok = valid[:, 2]
    err = np.array([pin.log3(r_true.T @ Rotation.from_quat(qq).as_matrix()) for qq in quats[ok, 2]])
    # per-axis std of the body-frame noise rotation: sigma within 10 % (n ≈ 1200 samples)
    assert np.std(err, axis=0, ddof=1) == pytest.approx(np.full(3, sigma), rel=0.1)
    assert np.max(np.abs(err.mean(axis=0))) < 4 * sigma / math.sqrt(ok.sum())


def test_pressure_sensor_rate_and_noise():
    params = grub()
    cfg = SensorConfig(pressure=PressureSensorConfig(noise_kpa=0.5), mocap=None)
    plant = FakePlant(0.0, np.zeros(1), np.zeros(1), np.array([40.0, 20.0]), np.zeros(1))
    got = _readings(Sensors(params, cfg, DT, seed=1), plant, PressureReading, 1200 * 2)
    assert len(got) == 2000  # 1 kHz for 2 s
    p = np.array([r.p_kpa for _, r in got])
    assert np.mean(p, axis=0) == pytest.approx([40.0, 20.0], abs=4 * 0.5 / math.sqrt(2000))
    assert np.std(p, axis=0, ddof=1) == pytest.approx([0.5, 0.5], rel=0.08)


@pytest.mark.parametrize("q,v,a", [(0.0, 0.0, 0.0), (0.7, 0.0, 0.0), (-0.4, 2.0, 0.0), (0.3, -1.5, 12.0)])
def test_grub_accelerometers_measure_gravity_and_link_acceleration(q, v, a):
    params = grub()
    cfg = SensorConfig(pressure=None, mocap=None, accel=AccelConfig(noise_m_s2=0.0))
    plant = FakePlant(0.0, np.array([q]), np.array([v]), np.zeros(2), np.array([a]))
    ((_, r),) = _readings(Sensors(params, cfg, DT), plant, AccelReading, 1)
    length, g = 0.35, 9.81
    # Sensors at the link tip (DH frame 1, x along the link, y = z0 × x): hanging at q = 0, x points down.
    expected = [-length * v**2 - g * math.cos(q), length * a + g * math.sin(q)]
    assert r.accel_m_s2 == pytest.approx(expected, abs=1e-9)


def test_defaults_and_seeds():
    assert default_sensor_config(grub()).accel is not None and default_sensor_config(grub()).mocap is None
    assert default_sensor_config(king_louie_arm()).mocap is not None
    params = king_louie_arm()
    plant = _arm_plant(np.zeros(6))
    runs = [
        np.array(
            [r.quat_xyzw for _, r in _readings(Sensors(params, SensorConfig(), DT, seed=s), plant, MocapReading, 40)]
        )
        for s in (5, 5, 6)
    ]
    assert np.array_equal(runs[0], runs[1], equal_nan=True)
    assert not np.array_equal(runs[0], runs[2], equal_nan=True)


def test_bad_sensor_configs_raise():
    with pytest.raises(ParameterError, match="dropout_prob"):
        MocapConfig(dropout_prob=1.0)
    with pytest.raises(ParameterError, match="latency_s"):
        MocapConfig(latency_s=-0.001)
    with pytest.raises(ParameterError, match="noise"):
        PressureSensorConfig(noise_kpa=-1.0)
    with pytest.raises(ParameterError, match="rate_hz"):
        Sensors(grub(), SensorConfig(pressure=PressureSensorConfig(rate_hz=5000.0), mocap=None), DT)
    with pytest.raises(ParameterError, match="frames"):
        Sensors(grub(), SensorConfig(mocap=MocapConfig(frames=("link4",))), DT)
