"""One exception hierarchy for nmpc_arm; every exception carries the offending values."""

from __future__ import annotations

from typing import Any

import numpy as np

_F64 = np.dtype(np.float64)
_ALL = np.logical_and.reduce


class NmpcArmError(Exception):
    """Base class of every error raised by nmpc_arm."""


class ParameterError(NmpcArmError, ValueError):
    """A parameter is outside its allowed range.

    Attributes: field (name), value (what was given), allowed (the range or rule, as text).
    """

    def __init__(self, field: str, value: Any, allowed: str, where: str = "") -> None:
        self.field, self.value, self.allowed, self.where = field, value, allowed, where
        prefix = f"{where}: " if where else ""
        super().__init__(f"{prefix}{field} = {value!r} is invalid; allowed: {allowed}")


class ParameterFileError(NmpcArmError, ValueError):
    """A parameter file is malformed. Attributes: path, key, reason."""

    def __init__(self, path: Any, key: str, reason: str) -> None:
        self.path, self.key, self.reason = path, key, reason
        super().__init__(f"{path}: key '{key}': {reason}")


class ShapeError(NmpcArmError, ValueError):
    """An array has the wrong shape. Attributes: name, shape, expected."""

    def __init__(self, name: str, shape: Any, expected: Any) -> None:
        self.name, self.shape, self.expected = name, tuple(shape), expected
        super().__init__(f"{name} has shape {tuple(shape)}, expected {expected}")


class NonFiniteError(NmpcArmError, ValueError):
    """An input contains NaN or inf. Attributes: name, value."""

    def __init__(self, name: str, value: Any) -> None:
        self.name, self.value = name, value
        super().__init__(f"{name} contains non-finite values: {value!r}")


class GoalOutOfLimitsError(NmpcArmError, ValueError):
    """A goal joint angle lies outside the joint limits. Attributes: joint, value_rad, limits_rad."""

    def __init__(self, joint: str, value_rad: float, limits_rad: tuple[float, float]) -> None:
        self.joint, self.value_rad, self.limits_rad = joint, value_rad, limits_rad
        super().__init__(
            f"goal for joint '{joint}' = {value_rad:.6g} rad is outside its limits "
            f"[{limits_rad[0]:.6g}, {limits_rad[1]:.6g}] rad"
        )


class PressureLimitError(NmpcArmError, ValueError):
    """A pressure is outside its limits. Attributes: joint, value_kpa, limit_kpa."""

    def __init__(self, joint: str, value_kpa: float, limit_kpa: float) -> None:
        self.joint, self.value_kpa, self.limit_kpa = joint, value_kpa, limit_kpa
        super().__init__(f"pressure for joint '{joint}' = {value_kpa:.6g} kPa breaks limit {limit_kpa:.6g} kPa")


class SensorError(NmpcArmError, RuntimeError):
    """Sensor data unusable for too long (long outage). Attributes: sensor, outage_s, limit_s."""

    def __init__(self, sensor: str, outage_s: float, limit_s: float) -> None:
        self.sensor, self.outage_s, self.limit_s = sensor, outage_s, limit_s
        super().__init__(f"sensor '{sensor}' has had no valid sample for {outage_s:.4g} s (limit {limit_s:.4g} s)")


class OutputPathError(NmpcArmError, ValueError):
    """An output path (--json, --out) cannot be written. Attributes: option, path, reason."""

    def __init__(self, option: str, path: Any, reason: str) -> None:
        self.option, self.path, self.reason = option, path, reason
        super().__init__(f"{option} {str(path)!r}: {reason}")


class InfeasibleSettingsError(NmpcArmError, ValueError):
    """Controller settings that cannot be satisfied (e.g. a slew limit too small to move at all)."""


class DTypeError(NmpcArmError, TypeError):
    """An array is not made of real numbers (bool, complex, text, objects). Attributes: name, dtype."""

    def __init__(self, name: str, dtype: Any) -> None:
        self.name, self.dtype = name, dtype
        super().__init__(f"{name} has dtype {dtype}, expected real numbers (int or float)")


def real_array(name: str, value) -> np.ndarray:
    """value as a float64 array copy; DTypeError for bool, complex, text or object entries (which a
    float conversion would silently truncate, map to 0/1 or fail on obscurely)."""
    try:
        raw = np.asarray(value)
    except (ValueError, TypeError):  # ragged sequences
        raise DTypeError(name, "ragged/object") from None
    if raw.dtype.kind not in "iuf":
        raise DTypeError(name, raw.dtype)
    return np.array(raw, dtype=float, copy=True)


def check_vector(name: str, value, size: int) -> np.ndarray:
    """value as a float copy of shape (size,); raises DTypeError / ShapeError / NonFiniteError (naming it)."""
    if type(value) is np.ndarray and value.dtype == _F64 and value.shape == (size,):  # the common case, fast
        a = value.copy()
        if _ALL(np.isfinite(a)):  # (np.all's Python wrapper costs more than the check)
            return a
    a = real_array(name, value)
    if a.shape != (size,):
        raise ShapeError(name, a.shape, (size,))
    if not np.isfinite(a).all():
        raise NonFiniteError(name, a)
    return a


class WireError(NmpcArmError, ValueError):
    """A message that breaks the wire schema (nmpc_arm.wire.messages), or a robot that cannot be reached.
    Attributes: field (what is wrong), value (what came), expected (what the schema wants)."""

    def __init__(self, field: str, value: Any, expected: str) -> None:
        self.field, self.value, self.expected = field, value, expected
        super().__init__(f"wire: {field} = {value!r}; expected {expected}")
