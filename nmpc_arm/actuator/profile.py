"""Plant profiles and the hardware parameter set.

Profiles (PlantConfig.profile): 'ideal' — the plant as it was before the hardware terms (first-order-like
PID loop with an orifice valve, the controllers' torque law, rigid known kinematics); 'hardware' — the
HardwarePlant (hardware_plant.py) with every term of HardwareParams that is not None.

HardwareParams always has the pneumatics (bladder, valve, pid); each other field is one named,
switchable effect (EFFECTS), None when off. In a parameter file it is the optional ``[hardware]`` table:
``[hardware.<effect>]`` sub-tables, missing keys taking the defaults; with a ``[hardware]`` table present,
an effect whose sub-table is absent is off (a file without ``[hardware]`` gets default_hardware).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace
from typing import Any

from ..errors import ParameterError, ParameterFileError
from ..signals import DEFAULT_MOCAP_FRAMES
from .bladder import BladderParams
from .delay import DelayParams
from .drift import DriftParams, LeakParams
from .fabric import CoContractionParams, FrictionParams, HysteresisParams, TorqueGainParams
from .pid import PressurePidParams
from .structure import BaseSwayParams, KinematicErrorParams, LinkComplianceParams
from .valve import ValveParams

PLANT_PROFILES = ("ideal", "hardware")
REQUIRED = {"bladder": BladderParams, "valve": ValveParams, "pid": PressurePidParams}
EFFECT_TYPES = {
    "delay": DelayParams, "co_contraction": CoContractionParams, "torque_gain": TorqueGainParams,
    "hysteresis": HysteresisParams, "friction": FrictionParams, "drift": DriftParams, "leak": LeakParams,
    "base_sway": BaseSwayParams, "link_compliance": LinkComplianceParams, "kinematic_errors": KinematicErrorParams,
}
EFFECTS = tuple(EFFECT_TYPES)
KINEMATIC_ERROR_SEED = 12  # the preset robots' (fixed) kinematic errors
# The grub's pressure PID (its own valves and rig): a fifth of the bandwidth the default tuning gives, a
# small step first order at α ≈ 3 1/s; fitted to Table 1's rise times (docs/model.md, calibration).
GRUB_PID = PressurePidParams(bandwidth_scale=0.2)


@dataclass(frozen=True)
class HardwareParams:
    """The hardware actuator and structure of one arm (module docstring); each effect None = off."""

    bladder: BladderParams = BladderParams()
    valve: ValveParams = ValveParams()
    pid: PressurePidParams = PressurePidParams()
    delay: DelayParams | None = None
    co_contraction: CoContractionParams | None = None
    torque_gain: TorqueGainParams | None = None
    hysteresis: HysteresisParams | None = None
    friction: FrictionParams | None = None
    drift: DriftParams | None = None
    leak: LeakParams | None = None
    base_sway: BaseSwayParams | None = None
    link_compliance: LinkComplianceParams | None = None
    kinematic_errors: KinematicErrorParams | None = None

    def __post_init__(self) -> None:
        for name, cls in {**REQUIRED, **EFFECT_TYPES}.items():
            v = getattr(self, name)
            if not (isinstance(v, cls) or (v is None and name in EFFECT_TYPES)):
                raise ParameterError(name, v, f"a {cls.__name__}" + (" or None" if name in EFFECT_TYPES else ""),
                                     "HardwareParams")

    @property
    def effects_on(self) -> tuple[str, ...]:
        return tuple(e for e in EFFECTS if getattr(self, e) is not None)

    def without(self, *names: str) -> HardwareParams:
        """A copy with the named effects off."""
        _check_names(names)
        return replace(self, **{n: None for n in names})

    def only(self, *names: str) -> HardwareParams:
        """A copy with only the named effects on (the pneumatics always)."""
        _check_names(names)
        return self.without(*(e for e in EFFECTS if e not in names))


def _check_names(names) -> None:
    bad = [n for n in names if n not in EFFECTS]
    if bad:
        raise ParameterError("effect", bad[0], f"one of {EFFECTS}", "HardwareParams")


def default_hardware(params) -> HardwareParams:
    """Every effect on, with the calibrated defaults (docs/model.md, 'The hardware profile'). The
    structural terms (base sway, link bending, kinematic errors) only for an arm (n_joints > 1): the
    grub is a one-joint rig on a fixed base, with its own PID tuning (GRUB_PID). params: an ArmParams."""
    limits = [max(abs(j.q_min_rad), abs(j.q_max_rad)) for j in params.actuated_joints()]
    hw = HardwareParams(
        bladder=BladderParams(stroke_rad=max(2.0, max(limits) + 0.6)),
        delay=DelayParams(), co_contraction=CoContractionParams(), torque_gain=TorqueGainParams(),
        hysteresis=HysteresisParams(), friction=FrictionParams(), drift=DriftParams(), leak=LeakParams(),
    )
    if params.n_joints == 1:
        return replace(hw, pid=GRUB_PID)
    heavy = tuple(i for i, b in enumerate(params.links) if b.mass_kg >= 0.3)
    frames = tuple(f for f in DEFAULT_MOCAP_FRAMES if int(f[4:]) <= params.n_joints)
    return replace(hw, base_sway=BaseSwayParams(), link_compliance=LinkComplianceParams(joints=heavy),
                   kinematic_errors=KinematicErrorParams.drawn(params.n_joints, frames, KINEMATIC_ERROR_SEED))


def _plain(v: Any) -> Any:
    if isinstance(v, tuple):
        return [_plain(x) for x in v]
    return v


def hardware_to_dict(hw: HardwareParams) -> dict[str, Any]:
    """The [hardware] table: one sub-table per required part and per effect that is on."""
    out = {}
    for f in fields(hw):
        v = getattr(hw, f.name)
        if v is not None:
            out[f.name] = {k: _plain(x) for k, x in asdict(v).items()}
    return out


def _tuples(v: Any) -> Any:
    return tuple(_tuples(x) for x in v) if isinstance(v, list) else v


def hardware_from_dict(table: Any, path: Any = "<dict>") -> HardwareParams:
    """Inverse of hardware_to_dict; ParameterFileError naming 'hardware.<part>.<key>' on any problem."""
    if not isinstance(table, dict):
        raise ParameterFileError(path, "hardware", f"expected a table, got {table!r}")
    kinds = {**REQUIRED, **EFFECT_TYPES}
    unknown = sorted(set(table) - set(kinds))
    if unknown:
        raise ParameterFileError(path, f"hardware.{unknown[0]}", f"unknown part; expected one of {sorted(kinds)}")
    parts = {}
    for name, sub in table.items():
        key = f"hardware.{name}"
        if not isinstance(sub, dict):
            raise ParameterFileError(path, key, f"expected a table, got {sub!r}")
        cls = kinds[name]
        allowed = {f.name for f in fields(cls)}
        extra = sorted(set(sub) - allowed)
        if extra:
            raise ParameterFileError(path, f"{key}.{extra[0]}", f"unknown key; expected one of {sorted(allowed)}")
        try:
            parts[name] = cls(**{k: _tuples(v) for k, v in sub.items()})
        except ParameterError as exc:
            raise ParameterFileError(path, f"{key}.{exc.field}", str(exc)) from exc
        except (TypeError, ValueError) as exc:
            raise ParameterFileError(path, key, str(exc)) from exc
    return HardwareParams(**parts)


def with_profile(params, profile: str):
    """params as the robot of a plant profile: 'hardware' gives it its hardware (its own [hardware] table,
    else default_hardware), 'ideal' takes it away. params: an ArmParams."""
    check_profile(profile)
    if profile == "ideal":
        return replace(params, hardware=None)
    return params if params.hardware is not None else replace(params, hardware=default_hardware(params))


def profile_of(params) -> str:
    """The profile of the robot `params` describes: 'hardware' when it has a hardware table, else 'ideal'."""
    return "hardware" if params.hardware is not None else "ideal"


def check_profile(profile: str) -> str:
    if profile not in PLANT_PROFILES:
        raise ParameterError("profile", profile, f"one of {PLANT_PROFILES}", "PlantConfig")
    return profile


__all__ = ["EFFECTS", "PLANT_PROFILES", "HardwareParams", "check_profile", "default_hardware", "hardware_from_dict",
           "hardware_to_dict", "profile_of", "with_profile"]
