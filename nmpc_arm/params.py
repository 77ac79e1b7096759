"""Parameter sets: one pneumatic joint, and a whole arm (DH chain, link bodies, joints).

Units are SI except pressures [kPa]. Stiffness convention: the fabric's torque is *restoring*,
``tau_stiff = -k_s(q)·q`` with ``k_s(q) = k_stiff_nm_per_rad + k_stiff_quad_nm_per_rad3·q² >= 0``
(the paper writes ``+K_s·q`` with a signed K_s; here the coefficients are non-negative and the sign
is in the law). See docs/model.md for how each preset value was chosen.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Sequence
from dataclasses import MISSING as dataclasses_MISSING
from dataclasses import asdict, dataclass, fields, replace
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from .errors import ParameterError, ParameterFileError
from .kinematics import DHRow, LinkBody

P_ATM_KPA = 0.0  # gauge pressures throughout
SUPPLY_KPA = 172.4  # the paper's regulated compressor supply (25 psi gauge)


# Physically plausible ranges [lo, hi] of the joint parameters (a value outside is refused: a typo or a unit
# mistake, never a real soft joint). Wide on purpose: one to three orders of magnitude around the presets.
PLAUSIBLE_RANGES: dict[str, tuple[float, float]] = {
    "gamma0_nm_per_kpa": (0.0, 10.0),          # bladder torque gain: presets 0.02–0.16 N·m/kPa
    "gamma1_nm_per_kpa": (0.0, 10.0),
    "k_stiff_nm_per_rad": (0.0, 1e4),          # fabric stiffness: presets 0.5–40 N·m/rad
    "k_stiff_quad_nm_per_rad3": (0.0, 1e5),
    "kd_nms_per_rad": (0.0, 1e4),              # damping: presets 0.25–4 N·m·s/rad
    "alpha_per_s": (0.0, 1e4),                 # pressure-loop bandwidth: presets 12–18 1/s
    "beta_per_s": (0.0, 1e4),
    "slew_kpa_per_s": (0.0, 1e6),              # command slew: preset 600 kPa/s
    "q_min_rad": (-2.0 * math.pi, 2.0 * math.pi),
    "q_max_rad": (-2.0 * math.pi, 2.0 * math.pi),
}


@dataclass(frozen=True)
class JointParams:
    """One joint: two antagonistic bladders, restoring fabric stiffness, damping, limits.

    gamma0/1_nm_per_kpa: bladder torque gains [N·m/kPa] (bladder 0 pushes +q, bladder 1 pushes -q).
    k_stiff_nm_per_rad, k_stiff_quad_nm_per_rad3: k_s(q) = k0 + k2·q² [N·m/rad].
    kd_nms_per_rad: viscous damping [N·m·s/rad].
    alpha_per_s, beta_per_s: first-order pressure model dP/dt = -alpha·P + beta·Pd [1/s].
    p_min_kpa, p_max_kpa: commanded-pressure limits [kPa]; slew_kpa_per_s: |dPd/dt| limit [kPa/s].
    q_min_rad, q_max_rad: joint limits [rad].
    actuated: False for a passive joint (no bladders; gammas must be 0).
    Values outside PLAUSIBLE_RANGES are refused (ParameterError).
    """

    name: str
    gamma0_nm_per_kpa: float
    gamma1_nm_per_kpa: float
    k_stiff_nm_per_rad: float
    k_stiff_quad_nm_per_rad3: float
    kd_nms_per_rad: float
    alpha_per_s: float
    beta_per_s: float
    p_min_kpa: float = 0.0
    p_max_kpa: float = 117.2
    slew_kpa_per_s: float = 600.0
    q_min_rad: float = -math.radians(90.0)
    q_max_rad: float = math.radians(90.0)
    actuated: bool = True

    def __post_init__(self) -> None:
        where = f"JointParams '{self.name}'"
        if not isinstance(self.name, str) or not self.name:
            raise ParameterError("name", self.name, "a non-empty string", "JointParams")
        for f in fields(self):
            if f.type in ("float", float):
                v = getattr(self, f.name)
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                    raise ParameterError(f.name, v, "a finite number", where)
                object.__setattr__(self, f.name, float(v))
        if not isinstance(self.actuated, bool):
            raise ParameterError("actuated", self.actuated, "true or false", where)
        for name, (lo, hi) in PLAUSIBLE_RANGES.items():
            v = getattr(self, name)
            too_big = v > hi  # the lower bounds of the coefficients (> 0, >= 0) are checked below
            if too_big or (name.startswith("q_") and v < lo):
                raise ParameterError(name, v, f"physically plausible: within [{lo:.6g}, {hi:.6g}] "
                                     "(params.PLAUSIBLE_RANGES)", where)
        nonneg = ("k_stiff_nm_per_rad", "k_stiff_quad_nm_per_rad3", "kd_nms_per_rad")
        for name in nonneg:
            if getattr(self, name) < 0.0:
                raise ParameterError(name, getattr(self, name),
                                     ">= 0 (restoring stiffness / dissipative damping)", where)
        if self.actuated:
            for name in ("gamma0_nm_per_kpa", "gamma1_nm_per_kpa", "alpha_per_s", "beta_per_s", "slew_kpa_per_s"):
                if getattr(self, name) <= 0.0:
                    raise ParameterError(name, getattr(self, name), "> 0 for an actuated joint", where)
            if self.p_min_kpa < P_ATM_KPA:
                raise ParameterError("p_min_kpa", self.p_min_kpa,
                                     f">= {P_ATM_KPA} kPa (gauge; bladders cannot pull vacuum)", where)
            if self.p_max_kpa > SUPPLY_KPA:
                raise ParameterError("p_max_kpa", self.p_max_kpa, f"<= supply pressure {SUPPLY_KPA} kPa", where)
            if not self.p_min_kpa < self.p_max_kpa:
                raise ParameterError("p_max_kpa", self.p_max_kpa, f"> p_min_kpa = {self.p_min_kpa}", where)
        else:
            for name in ("gamma0_nm_per_kpa", "gamma1_nm_per_kpa"):
                if getattr(self, name) != 0.0:
                    raise ParameterError(name, getattr(self, name), "0 for a passive joint (it has no bladders)", where)
        if not self.q_min_rad < self.q_max_rad:
            raise ParameterError("q_max_rad", self.q_max_rad, f"> q_min_rad = {self.q_min_rad}", where)

    def stiffness_nm_per_rad(self, q: Any) -> Any:
        """Secant stiffness k_s(q) = k0 + k2·q² [N·m/rad]; numpy or CasADi q [rad]."""
        return self.k_stiff_nm_per_rad + self.k_stiff_quad_nm_per_rad3 * q * q

    def stiffness_slope_nm_per_rad(self, q: Any) -> Any:
        """Tangent stiffness d(k_s(q)·q)/dq = k0 + 3·k2·q² [N·m/rad]; numpy or CasADi q [rad]."""
        return self.k_stiff_nm_per_rad + 3.0 * self.k_stiff_quad_nm_per_rad3 * q * q


@dataclass(frozen=True)
class ArmParams:
    """A serial arm (the grub is a one-joint arm).

    dh: one DHRow per joint; links: one LinkBody per joint (link i+1's body in DH frame i+1);
    joints: one JointParams per joint (passive ones with actuated=False);
    ee_offset_m: end-effector point in the last DH frame [m]; gravity_m_s2: gravity in the world frame;
    base_rpy_rad: orientation of DH frame 0 in the world (roll, pitch, yaw) [rad];
    hardware: the arm's actuator.HardwareParams for the 'hardware' plant profile (the optional
    [hardware] table of a parameter file; None: actuator.default_hardware). Controllers never read it.
    """

    name: str
    dh: tuple[DHRow, ...]
    links: tuple[LinkBody, ...]
    joints: tuple[JointParams, ...]
    ee_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gravity_m_s2: tuple[float, float, float] = (0.0, 0.0, -9.81)
    base_rpy_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    hardware: Any = None

    def __post_init__(self) -> None:
        where = f"ArmParams '{self.name}'"
        if not isinstance(self.name, str) or not self.name:
            raise ParameterError("name", self.name, "a non-empty string", "ArmParams")
        object.__setattr__(self, "dh", tuple(self.dh))
        object.__setattr__(self, "links", tuple(self.links))
        object.__setattr__(self, "joints", tuple(self.joints))
        n = len(self.joints)
        if n == 0:
            raise ParameterError("joints", self.joints, "at least one joint", where)
        if len(self.dh) != n:
            raise ParameterError("dh", f"{len(self.dh)} rows", f"one row per joint ({n})", where)
        if len(self.links) != n:
            raise ParameterError("links", f"{len(self.links)} bodies", f"one body per joint ({n})", where)
        names = [j.name for j in self.joints]
        if len(set(names)) != n:
            raise ParameterError("joints", names, "unique joint names", where)
        if not any(j.actuated for j in self.joints):
            raise ParameterError("joints", names, "at least one actuated joint", where)
        for fname in ("ee_offset_m", "gravity_m_s2", "base_rpy_rad"):
            v = getattr(self, fname)
            if len(v) != 3 or not all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                      and math.isfinite(x) for x in v):
                raise ParameterError(fname, v, "3 finite numbers", where)
            object.__setattr__(self, fname, tuple(float(x) for x in v))
        if self.hardware is not None:
            from .actuator.profile import HardwareParams

            if not isinstance(self.hardware, HardwareParams):
                raise ParameterError("hardware", self.hardware, "an actuator.HardwareParams or None", where)

    @property
    def n_joints(self) -> int:
        return len(self.joints)

    @cached_property
    def actuated_indices(self) -> tuple[int, ...]:
        """Indices of the joints that have bladders."""
        return tuple(i for i, j in enumerate(self.joints) if j.actuated)

    @property
    def n_actuated(self) -> int:
        return len(self.actuated_indices)

    @cached_property
    def actuated_q_limits_rad(self) -> tuple[np.ndarray, np.ndarray]:
        """(q_min, q_max) [rad] of the actuated joints, each (na,), read only (the per-step goal check)."""
        lo = np.array([self.joints[i].q_min_rad for i in self.actuated_indices])
        hi = np.array([self.joints[i].q_max_rad for i in self.actuated_indices])
        lo.setflags(write=False)
        hi.setflags(write=False)
        return lo, hi

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.joints)

    @property
    def q_limits_rad(self) -> tuple[np.ndarray, np.ndarray]:
        """(q_min, q_max) [rad], each (n_joints,)."""
        return (np.array([j.q_min_rad for j in self.joints]), np.array([j.q_max_rad for j in self.joints]))

    def actuated_joints(self) -> tuple[JointParams, ...]:
        return tuple(self.joints[i] for i in self.actuated_indices)

    def with_joints(self, joints: Sequence[JointParams], name: str | None = None) -> ArmParams:
        """A copy with other joint parameters (e.g. identified ones)."""
        return replace(self, joints=tuple(joints), name=name or self.name)

    def model(self):  # -> pinocchio.Model
        """The Pinocchio model of this arm, built once per parameter set and shared by every consumer:
        read it, never edit it (build_model and kinematics.with_payload give copies to edit)."""
        shared = self.__dict__.get("_shared_model")
        if shared is None:
            shared = self.build_model()
            object.__setattr__(self, "_shared_model", shared)
        return shared

    def __getstate__(self) -> dict:
        """Pickled state: the fields (cached derived values, e.g. the shared model, are rebuilt)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def build_model(self):  # -> pinocchio.Model
        """A new Pinocchio model of this arm (see kinematics.build_model), free to edit."""
        import pinocchio as pin

        from .kinematics import build_model

        base = pin.SE3(pin.rpy.rpyToMatrix(np.asarray(self.base_rpy_rad)), np.zeros(3))
        return build_model(
            self.dh, self.links, joint_names=self.joint_names, ee_offset_m=self.ee_offset_m,
            gravity_m_s2=self.gravity_m_s2, base_placement=base, name=self.name,
        )


# --------------------------------------------------------------------------- presets

def grub() -> ArmParams:
    """The paper's one-DoF test joint: a light link hanging along gravity at q = 0.

    DH frame 0: x0 down (along gravity), z0 forward (the joint axis), so q = 0 hangs and gravity adds a
    small restoring torque m·g·(L/2)·sin q, as in the paper's eq. (1).
    """
    length, half_pi = 0.35, 0.5 * math.pi
    joint = JointParams(
        name="grub", gamma0_nm_per_kpa=0.10, gamma1_nm_per_kpa=0.10,
        k_stiff_nm_per_rad=5.0, k_stiff_quad_nm_per_rad3=2.5, kd_nms_per_rad=2.5,
        alpha_per_s=15.0, beta_per_s=15.0, p_min_kpa=0.0, p_max_kpa=117.2, slew_kpa_per_s=600.0,
        q_min_rad=math.radians(-80.0), q_max_rad=math.radians(80.0),
    )
    return ArmParams(
        name="grub",
        dh=(DHRow(a=length, alpha=0.0, d=0.0),),
        links=(LinkBody.rod_along_row(DHRow(a=length, alpha=0.0, d=0.0), 0.25, 0.06),),
        joints=(joint,),
        ee_offset_m=(0.0, 0.0, 0.0),
        gravity_m_s2=(0.0, 0.0, -9.81),
        base_rpy_rad=(0.0, half_pi, 0.0),
    )


def king_louie_arm() -> ArmParams:
    """King Louie's right arm: a passive shoulder joint plus five actuated joints.

    World frame: x forward, y left, z up (gravity -z). DH frame 0 sits at the torso centre with z0
    pointing forward. At q = 0 the arm hangs straight down from a shoulder 0.18 m to the right.
    Joint order: shoulder_passive (roll compliance of the shoulder mount about the forward axis at
    the torso centre; no bladders), shoulder_flexion, shoulder_abduction, humeral_rotation, elbow,
    wrist (the paper's joints 0–4).
    """
    shoulder_m, l_upper, l_fore, l_hand = 0.18, 0.33, 0.30, 0.12
    half_pi = 0.5 * math.pi
    dh = (
        DHRow(a=0.0, alpha=half_pi, d=0.0),                             # z0 forward: passive roll
        DHRow(a=0.0, alpha=half_pi, d=shoulder_m),                      # z1 lateral: flexion
        DHRow(a=0.0, alpha=half_pi, d=0.0, theta_offset=half_pi),       # z2 backward: abduction
        DHRow(a=0.0, alpha=half_pi, d=l_upper, theta_offset=half_pi),   # z3 down the upper arm
        DHRow(a=l_fore, alpha=0.0, d=0.0, theta_offset=half_pi),        # z4 lateral: elbow
        DHRow(a=l_hand, alpha=0.0, d=0.0),                              # z5 lateral: wrist
    )
    tiny = LinkBody(0.02, (0.0, 0.0, 0.0), (1e-5, 1e-5, 1e-5, 0.0, 0.0, 0.0))
    links = (
        tiny,  # shoulder mount
        tiny,  # flexion housing
        tiny,  # abduction housing
        LinkBody.rod_along_row(dh[3], 0.55, 0.07),  # upper arm, shoulder -> elbow
        LinkBody.rod_along_row(dh[4], 0.35, 0.055),  # forearm, elbow -> wrist
        LinkBody.rod_along_row(dh[5], 0.20, 0.05),  # hand with gripper
    )

    def j(name, gamma, k0, k2, kd, alpha, qlim_deg, slew=600.0):
        return JointParams(
            name=name, gamma0_nm_per_kpa=gamma, gamma1_nm_per_kpa=gamma, k_stiff_nm_per_rad=k0,
            k_stiff_quad_nm_per_rad3=k2, kd_nms_per_rad=kd, alpha_per_s=alpha, beta_per_s=alpha,
            slew_kpa_per_s=slew, q_min_rad=math.radians(qlim_deg[0]), q_max_rad=math.radians(qlim_deg[1]),
        )

    joints = (
        JointParams(
            name="shoulder_passive", gamma0_nm_per_kpa=0.0, gamma1_nm_per_kpa=0.0,
            k_stiff_nm_per_rad=40.0, k_stiff_quad_nm_per_rad3=0.0, kd_nms_per_rad=4.0,
            alpha_per_s=0.0, beta_per_s=0.0, q_min_rad=math.radians(-30.0), q_max_rad=math.radians(30.0),
            actuated=False,
        ),
        j("shoulder_flexion", 0.16, 6.0, 3.0, 3.5, 12.0, (-45.0, 110.0)),
        j("shoulder_abduction", 0.14, 5.0, 2.5, 3.0, 12.0, (-30.0, 90.0)),
        j("humeral_rotation", 0.05, 1.5, 0.8, 0.8, 15.0, (-70.0, 70.0)),
        j("elbow", 0.08, 2.5, 1.2, 1.2, 15.0, (-10.0, 120.0)),
        j("wrist", 0.02, 0.5, 0.25, 0.25, 18.0, (-70.0, 70.0)),
    )
    return ArmParams(name="king_louie_arm", dh=dh, links=links, joints=joints,
                     ee_offset_m=(0.0, 0.0, 0.0), gravity_m_s2=(0.0, 0.0, -9.81),
                     base_rpy_rad=(0.0, half_pi, 0.0))


PRESETS = {"grub": grub, "king_louie_arm": king_louie_arm}


def preset(name: str) -> ArmParams:
    """A preset by name ('grub' or 'king_louie_arm')."""
    try:
        return PRESETS[name]()
    except KeyError:
        raise ParameterError("preset", name, f"one of {sorted(PRESETS)}") from None


def resolve_params(spec: str) -> ArmParams:
    """A preset name or the path of a TOML parameter file."""
    return preset(spec) if spec in PRESETS else load_params(spec)


# --------------------------------------------------------------------------- TOML I/O

_FORMAT_VERSION = 1


def params_to_dict(params: ArmParams) -> dict[str, Any]:
    """A plain, TOML-ready dict of an ArmParams (a [hardware] table only when it has one)."""
    out = {
        "format_version": _FORMAT_VERSION,
        "name": params.name,
        "ee_offset_m": list(params.ee_offset_m),
        "gravity_m_s2": list(params.gravity_m_s2),
        "base_rpy_rad": list(params.base_rpy_rad),
        "joints": [
            {**asdict(jp), "dh": asdict(dh),
             "link": {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(lb).items()}}
            for jp, dh, lb in zip(params.joints, params.dh, params.links, strict=True)
        ],
    }
    if params.hardware is not None:
        from .actuator.profile import hardware_to_dict

        out["hardware"] = hardware_to_dict(params.hardware)
    return out


def save_params(params: ArmParams, path: str | Path) -> Path:
    """Write params as TOML, atomically (floats written exactly: the round trip is bit-exact)."""
    from .files import write_atomic

    return write_atomic(path, tomli_w.dumps(params_to_dict(params)).encode())


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _check_toml_type(path, key: str, value: Any, annotation: Any) -> None:
    """Raise ParameterFileError(path, key) unless a TOML value has the type a field annotation names
    ('float', 'str', 'bool' or 'tuple[float, ...]' of a fixed length)."""
    ann = str(annotation)
    if ann == "float":
        ok, want = _is_number(value), "a number"
    elif ann == "str":
        ok, want = isinstance(value, str), "a string"
    elif ann == "bool":
        ok, want = isinstance(value, bool), "true or false"
    elif ann.startswith("tuple["):
        size = ann.count("float")
        ok = isinstance(value, list) and len(value) == size and all(_is_number(v) for v in value)
        want = f"an array of {size} numbers"
    else:
        return
    if not ok:
        raise ParameterFileError(path, key, f"expected {want}, got {value!r}")


def _take(table: dict, cls, path, key_prefix: str):
    names = {f.name for f in fields(cls)}
    unknown = set(table) - names
    if unknown:
        raise ParameterFileError(path, f"{key_prefix}.{sorted(unknown)[0]}",
                                 f"unknown key; expected one of {sorted(names)}")
    required = {f.name for f in fields(cls)
                if f.default is dataclasses_MISSING and f.default_factory is dataclasses_MISSING}
    missing = required - set(table)
    if missing:
        raise ParameterFileError(path, f"{key_prefix}.{sorted(missing)[0]}", "missing")
    for f in fields(cls):
        if f.name in table:
            _check_toml_type(path, f"{key_prefix}.{f.name}", table[f.name], f.type)
    kwargs = {k: tuple(v) if isinstance(v, list) else v for k, v in table.items()}
    try:
        return cls(**kwargs)
    except ParameterError as exc:
        raise ParameterFileError(path, f"{key_prefix}.{exc.field}", str(exc)) from exc
    except (TypeError, ValueError) as exc:
        raise ParameterFileError(path, key_prefix, str(exc)) from exc


def params_from_dict(data: dict[str, Any], path: Any = "<dict>") -> ArmParams:
    """Inverse of params_to_dict, with errors naming the key."""
    if data.get("format_version") != _FORMAT_VERSION:
        raise ParameterFileError(path, "format_version",
                                 f"expected {_FORMAT_VERSION}, got {data.get('format_version')!r}")
    for key in ("name", "joints"):
        if key not in data:
            raise ParameterFileError(path, key, "missing")
    if not isinstance(data["joints"], list) or not data["joints"]:
        raise ParameterFileError(path, "joints", "must be a non-empty array of tables [[joints]]")
    _check_toml_type(path, "name", data["name"], "str")
    for key in ("ee_offset_m", "gravity_m_s2", "base_rpy_rad"):
        if key in data:
            _check_toml_type(path, key, data[key], "tuple[float, float, float]")
    joints, dh, links = [], [], []
    for i, jt in enumerate(data["joints"]):
        if not isinstance(jt, dict):
            raise ParameterFileError(path, f"joints[{i}]", f"expected a table, got {jt!r}")
        jt = dict(jt)
        for sub in ("dh", "link"):
            if sub not in jt or not isinstance(jt[sub], dict):
                raise ParameterFileError(path, f"joints[{i}].{sub}", "missing table")
        dh.append(_take(jt.pop("dh"), DHRow, path, f"joints[{i}].dh"))
        links.append(_take(jt.pop("link"), LinkBody, path, f"joints[{i}].link"))
        joints.append(_take(jt, JointParams, path, f"joints[{i}]"))
    extra = set(data) - {"format_version", "name", "joints", "ee_offset_m", "gravity_m_s2", "base_rpy_rad",
                         "hardware"}
    if extra:
        raise ParameterFileError(path, sorted(extra)[0], "unknown key")
    hardware = None
    if "hardware" in data:
        from .actuator.profile import hardware_from_dict

        hardware = hardware_from_dict(data["hardware"], path)
    try:
        return ArmParams(
            name=data["name"], dh=tuple(dh), links=tuple(links), joints=tuple(joints),
            ee_offset_m=tuple(data.get("ee_offset_m", (0.0, 0.0, 0.0))),
            gravity_m_s2=tuple(data.get("gravity_m_s2", (0.0, 0.0, -9.81))),
            base_rpy_rad=tuple(data.get("base_rpy_rad", (0.0, 0.0, 0.0))), hardware=hardware,
        )
    except ParameterError as exc:
        raise ParameterFileError(path, exc.field, str(exc)) from exc


MAX_PARAM_FILE_BYTES = 4 * 1024 * 1024  # a parameter file is a few kB; refuse anything absurdly large


def load_params(path: str | Path) -> ArmParams:
    """Read an ArmParams from TOML. Every problem with the file — missing, a directory, unreadable, not
    UTF-8, too large, not TOML, nested too deep, a wrong or implausible value — raises ParameterFileError
    naming the file, the key and the reason."""
    path = Path(path)
    try:
        if path.stat().st_size > MAX_PARAM_FILE_BYTES:
            raise ParameterFileError(path, "-", f"larger than {MAX_PARAM_FILE_BYTES} bytes: not a parameter file")
        text = path.read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise ParameterFileError(path, "-", "file not found") from None
    except IsADirectoryError:
        raise ParameterFileError(path, "-", "is a directory, not a parameter file") from None
    except OSError as exc:
        raise ParameterFileError(path, "-", f"cannot be read: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise ParameterFileError(path, "-", f"not UTF-8 text (byte {exc.start})") from None
    except ValueError as exc:  # e.g. an embedded NUL: not a path the OS accepts
        raise ParameterFileError(repr(str(path)), "-", f"not a valid path ({exc})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ParameterFileError(path, "-", f"not valid TOML: {exc}") from exc
    except RecursionError:
        raise ParameterFileError(path, "-", "not valid TOML: nested too deeply") from None
    try:
        return params_from_dict(data, path)
    except ParameterFileError:
        raise
    except (ParameterError, TypeError, ValueError, RecursionError) as exc:
        raise ParameterFileError(path, getattr(exc, "field", "-"), str(exc)) from exc
