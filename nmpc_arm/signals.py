"""Plain typed records that cross the hardware boundary (sensors in, estimates out).

A real robot driver produces the same records as the simulator, so estimators, controllers and the
runner never know which one they talk to. Arrays are float64 numpy arrays; units are in the names.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class StateEstimate:
    """The estimator's output, the controllers' input.

    t_s [s]; q_rad (n,) all joints (passive included); v_rad_s (n,); p_kpa (2·na,) measured bladder
    pressures (interleaved P0, P1 per actuated joint); degraded: True while predicting through
    dropouts, NaN or stale samples.
    """

    t_s: float
    q_rad: np.ndarray
    v_rad_s: np.ndarray
    p_kpa: np.ndarray
    degraded: bool = False

    def state_vector(self) -> np.ndarray:
        """x = [q, v, p] (2n + 2·na,) in the layout of nmpc_arm.pneumatics."""
        return np.concatenate([self.q_rad, self.v_rad_s, self.p_kpa])


@dataclass(frozen=True)
class ControlStep:
    """What every controller returns for one control step.

    u_kpa (2·na,) commanded pressures, always finite and within limits; x_pred (N+1, nx) predicted
    states or None; status: solver status text ('ok', 'fallback: ...'); solve_time_s [s] wall time of
    the step; iterations: solver iterations; fallback_used: True when u_kpa is not a fresh solution.
    info: extra per-controller figures (e.g. timing split).
    """

    u_kpa: np.ndarray
    x_pred: np.ndarray | None = None
    status: str = "ok"
    solve_time_s: float = 0.0
    iterations: int = 0
    fallback_used: bool = False
    info: dict = field(default_factory=dict)


@dataclass(frozen=True)
class PressureReading:
    """Measured bladder pressures (2·na,) [kPa] taken at t_s [s] (interleaved P0, P1)."""

    t_s: float
    p_kpa: np.ndarray


@dataclass(frozen=True)
class MocapReading:
    """Motion-capture orientations of tracked frames, taken at t_s [s].

    frames: names of the tracked Pinocchio frames (DH link frames, e.g. 'link1'); quat_xyzw (m, 4):
    each frame's orientation in the world frame as a unit quaternion (x, y, z, w), after the nominal
    marker→DH-frame rotation; valid (m,): False where a marker was not seen (its row is NaN).
    """

    t_s: float
    frames: tuple[str, ...]
    quat_xyzw: np.ndarray
    valid: np.ndarray


@dataclass(frozen=True)
class AccelReading:
    """Two perpendicular accelerometers on the grub's distal link, taken at t_s [s].

    accel_m_s2 (2,): specific force along the link's x and y axes [m/s²] (gravity included).
    """

    t_s: float
    accel_m_s2: np.ndarray


Reading = PressureReading | MocapReading | AccelReading


# Frames tracked by motion capture on King Louie's arm (the paper: a shoulder marker and markers on the
# first, second and third links): the shoulder mount after the passive joint, upper arm, forearm, hand.
DEFAULT_MOCAP_FRAMES: tuple[str, ...] = ("link1", "link4", "link5", "link6")
