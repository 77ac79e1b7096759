"""Parameter sets: validation errors name field and value; TOML files round-trip bit-exactly; a
malformed file raises ParameterFileError naming the file and the key."""

from __future__ import annotations

import copy
import math
import struct
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import tomli_w

from nmpc_arm.errors import ParameterError, ParameterFileError
from nmpc_arm.kinematics import DHRow, LinkBody
from nmpc_arm.params import (
    SUPPLY_KPA,
    ArmParams,
    JointParams,
    grub,
    king_louie_arm,
    load_params,
    params_to_dict,
    preset,
    resolve_params,
    save_params,
)


def _joint(**overrides) -> JointParams:
    base = dict(name="j", gamma0_nm_per_kpa=0.1, gamma1_nm_per_kpa=0.1, k_stiff_nm_per_rad=5.0,
                k_stiff_quad_nm_per_rad3=2.0, kd_nms_per_rad=2.0, alpha_per_s=15.0, beta_per_s=15.0)
    return JointParams(**{**base, **overrides})


# --------------------------------------------------------------------------- validation

@pytest.mark.parametrize(
    ("overrides", "field", "value_text"),
    [
        ({"kd_nms_per_rad": -0.5}, "kd_nms_per_rad", "-0.5"),
        ({"k_stiff_nm_per_rad": -1.0}, "k_stiff_nm_per_rad", "-1.0"),
        ({"k_stiff_quad_nm_per_rad3": -2.0}, "k_stiff_quad_nm_per_rad3", "-2.0"),
        ({"p_max_kpa": 180.0}, "p_max_kpa", "180.0"),
        ({"p_min_kpa": -5.0}, "p_min_kpa", "-5.0"),
        ({"p_min_kpa": 50.0, "p_max_kpa": 50.0}, "p_max_kpa", "50.0"),
        ({"q_min_rad": 0.5, "q_max_rad": 0.5}, "q_max_rad", "0.5"),
        ({"q_min_rad": 1.0, "q_max_rad": -1.0}, "q_max_rad", "-1.0"),
        ({"alpha_per_s": 0.0}, "alpha_per_s", "0.0"),
        ({"gamma0_nm_per_kpa": -0.1}, "gamma0_nm_per_kpa", "-0.1"),
        ({"slew_kpa_per_s": 0.0}, "slew_kpa_per_s", "0.0"),
        ({"kd_nms_per_rad": float("nan")}, "kd_nms_per_rad", "nan"),
        ({"beta_per_s": "fast"}, "beta_per_s", "'fast'"),
        ({"alpha_per_s": True}, "alpha_per_s", "True"),
        ({"actuated": 1}, "actuated", "1"),
        ({"name": ""}, "name", "''"),
    ],
)
def test_joint_validation_names_field_and_value(overrides, field, value_text):
    with pytest.raises(ParameterError) as exc:
        _joint(**overrides)
    assert exc.value.field == field
    assert f"{field} = {value_text}" in str(exc.value)


def test_p_max_error_names_the_supply():
    with pytest.raises(ParameterError, match=rf"p_max_kpa = 172.5 .*supply pressure {SUPPLY_KPA} kPa"):
        _joint(p_max_kpa=172.5)
    assert _joint(p_max_kpa=SUPPLY_KPA).p_max_kpa == SUPPLY_KPA  # the limit itself is allowed


def test_passive_joint_with_gammas_rejected():
    with pytest.raises(ParameterError, match=r"gamma1_nm_per_kpa = 0.2 .*passive joint") as exc:
        _joint(gamma0_nm_per_kpa=0.0, gamma1_nm_per_kpa=0.2, actuated=False)
    assert exc.value.field == "gamma1_nm_per_kpa"
    passive = _joint(gamma0_nm_per_kpa=0.0, gamma1_nm_per_kpa=0.0, alpha_per_s=0.0, beta_per_s=0.0,
                     actuated=False)
    assert not passive.actuated


def test_arm_validation():
    arm = grub()
    j2 = replace(arm.joints[0], name="second")
    with pytest.raises(ParameterError, match=r"dh = '1 rows' .*one row per joint \(2\)") as exc:
        replace(arm, joints=(arm.joints[0], j2), links=arm.links * 2)
    assert exc.value.field == "dh"
    with pytest.raises(ParameterError, match=r"links = '2 bodies' .*one body per joint \(1\)"):
        replace(arm, links=arm.links * 2)
    with pytest.raises(ParameterError, match="unique joint names"):
        replace(arm, dh=arm.dh * 2, links=arm.links * 2, joints=arm.joints * 2)
    with pytest.raises(ParameterError, match="at least one joint"):
        replace(arm, dh=(), links=(), joints=())
    passive = JointParams("p", 0.0, 0.0, 1.0, 0.0, 1.0, 0.0, 0.0, actuated=False)
    with pytest.raises(ParameterError, match="at least one actuated joint"):
        replace(arm, joints=(passive,))
    with pytest.raises(ParameterError, match=r"ee_offset_m = \(0.0, 0.0\)"):
        replace(arm, ee_offset_m=(0.0, 0.0))
    with pytest.raises(ParameterError, match=r"gravity_m_s2 = \(0.0, 0.0, inf\)"):
        replace(arm, gravity_m_s2=(0.0, 0.0, math.inf))
    with pytest.raises(ParameterError, match="name"):
        replace(arm, name="")


def test_presets_by_name():
    assert preset("grub") == grub() and resolve_params("king_louie_arm") == king_louie_arm()
    with pytest.raises(ParameterError, match=r"preset = 'no_such_arm'"):
        preset("no_such_arm")
    arm = king_louie_arm()
    assert arm.n_joints == 6 and arm.n_actuated == 5 and arm.actuated_indices == (1, 2, 3, 4, 5)
    assert not arm.joints[0].actuated and arm.joint_names[0] == "shoulder_passive"


# --------------------------------------------------------------------------- TOML round trip

def _bits(obj):
    """Every leaf as exact bits (float -> IEEE-754 bytes, so -0.0 != 0.0 and nan == nan)."""
    if isinstance(obj, dict):
        return {k: _bits(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_bits(v) for v in obj]
    if isinstance(obj, float):
        return ("f", struct.pack("<d", obj))
    return (type(obj).__name__, obj)


@pytest.mark.parametrize("make", [grub, king_louie_arm])
def test_toml_round_trip_is_bit_exact(tmp_path, make):
    params = make()
    path = save_params(params, tmp_path / "sub" / f"{params.name}.toml")
    loaded = load_params(path)
    assert loaded == params
    assert _bits(params_to_dict(loaded)) == _bits(params_to_dict(params))
    # and once more through the file: the text is a fixed point
    again = save_params(loaded, tmp_path / "again.toml")
    assert again.read_text() == path.read_text()
    assert resolve_params(str(path)) == params


def test_round_trip_keeps_awkward_floats(tmp_path):
    """Values with no short decimal form survive exactly (0.1 + 0.2, 1/3, pi/7, tiny inertias)."""
    arm = grub()
    joint = replace(arm.joints[0], gamma0_nm_per_kpa=0.1 + 0.2, kd_nms_per_rad=1.0 / 3.0,
                    q_max_rad=math.pi / 7.0)
    link = LinkBody(1e-300 + 0.25, (1.0 / 3.0, -0.0, 5e-324), (1e-7, 1e-7, 1.5e-7, 0.0, 0.0, 0.0))
    params = replace(arm, joints=(joint,), links=(link,), dh=(DHRow(math.e / 10, math.pi / 3, 0.0),))
    loaded = load_params(save_params(params, tmp_path / "odd.toml"))
    assert _bits(params_to_dict(loaded)) == _bits(params_to_dict(params))


# --------------------------------------------------------------------------- malformed files

def _write(tmp_path: Path, data: dict, name: str = "arm.toml") -> Path:
    path = tmp_path / name
    path.write_text(tomli_w.dumps(data))
    return path


def _base() -> dict:
    return copy.deepcopy(params_to_dict(king_louie_arm()))


def _assert_file_error(path: Path, key: str, reason_part: str = "") -> ParameterFileError:
    with pytest.raises(ParameterFileError) as exc:
        load_params(path)
    assert exc.value.key == key and Path(exc.value.path) == path
    assert str(path) in str(exc.value) and f"'{key}'" in str(exc.value)
    assert reason_part in str(exc.value)
    return exc.value


def test_invalid_toml(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text('name = "grub"\njoints = [\n')
    _assert_file_error(path, "-", "not valid TOML")


def test_missing_file(tmp_path):
    _assert_file_error(tmp_path / "nope.toml", "-", "file not found")


@pytest.mark.parametrize(
    ("mutate", "key", "reason_part"),
    [
        (lambda d: d["joints"][3].pop("kd_nms_per_rad"), "joints[3].kd_nms_per_rad", "missing"),
        (lambda d: d["joints"][0]["dh"].pop("alpha"), "joints[0].dh.alpha", "missing"),
        (lambda d: d["joints"][2].pop("link"), "joints[2].link", "missing"),
        (lambda d: d.pop("joints"), "joints", "missing"),
        (lambda d: d.pop("format_version"), "format_version", "expected 1"),
        (lambda d: d["joints"][1].update(colour="red"), "joints[1].colour", "unknown key"),
        (lambda d: d["joints"][1]["link"].update(volume_m3=1.0), "joints[1].link.volume_m3", "unknown key"),
        (lambda d: d.update(payload_kg=0.5), "payload_kg", "unknown key"),
        (lambda d: d["joints"][4].update(kd_nms_per_rad=-1.0), "joints[4].kd_nms_per_rad", "-1.0"),
        (lambda d: d["joints"][2].update(p_max_kpa=200.0), "joints[2].p_max_kpa", "supply pressure"),
        (lambda d: d["joints"][5].update(q_min_rad=2.0), "joints[5].q_max_rad", "q_min_rad = 2.0"),
        (lambda d: d["joints"][0].update(gamma0_nm_per_kpa=0.1), "joints[0].gamma0_nm_per_kpa", "passive"),
        (lambda d: d["joints"][1]["link"].update(mass_kg=-0.3), "joints[1].link.mass_kg", "-0.3"),
        (lambda d: d["joints"][1].update(kd_nms_per_rad="2"), "joints[1].kd_nms_per_rad", "a number"),
        (lambda d: d["joints"][1].update(actuated="yes"), "joints[1].actuated", "true or false"),
        (lambda d: d["joints"][1]["dh"].update(a=True), "joints[1].dh.a", "expected a number"),
        (lambda d: d["joints"][1]["link"].update(com_m=[0.0, 0.1]), "joints[1].link.com_m", "3 numbers"),
        (lambda d: d.update(gravity_m_s2="down"), "gravity_m_s2", "3 numbers"),
        (lambda d: d.update(name=7), "name", "expected a string"),
        (lambda d: d.update(joints=[1, 2]), "joints[0]", "expected a table"),
    ],
)
def test_malformed_file_names_file_and_key(tmp_path, mutate, key, reason_part):
    data = _base()
    mutate(data)
    _assert_file_error(_write(tmp_path, data), key, reason_part)


def test_wrong_dh_count_is_impossible_in_a_file_but_caught_in_code():
    """A file carries one dh table per joint, so the count can only go wrong in code."""
    arm = king_louie_arm()
    with pytest.raises(ParameterError, match=r"dh = '5 rows' .*one row per joint \(6\)"):
        ArmParams(name="x", dh=arm.dh[:5], links=arm.links, joints=arm.joints)


def test_tangent_stiffness_is_the_derivative_of_the_stiffness_torque():
    j = grub().joints[0]
    for q in (-1.0, 0.0, 0.3, 1.2):
        h = 1e-6
        fd = ((j.stiffness_nm_per_rad(q + h) * (q + h)) - (j.stiffness_nm_per_rad(q - h) * (q - h))) / (2 * h)
        assert abs(j.stiffness_slope_nm_per_rad(q) - fd) < 1e-6


# ----------------------------------------------------------------- every file problem is a ParameterFileError

def _good_text(tmp_path) -> str:
    return save_params(grub(), tmp_path / "good.toml").read_text()


@pytest.mark.parametrize("make, reason", [
    (lambda d: d, "is a directory"),
    (lambda d: (d / "bin.toml").write_bytes(b"name = \"\xff\xfe\"\n") and d / "bin.toml", "not UTF-8"),
    (lambda d: (d / "deep.toml").write_text("x = " + "[" * 50_000 + "]" * 50_000) and d / "deep.toml",
     "not valid TOML"),
    (lambda d: (d / "garbage.toml").write_text("= = =") and d / "garbage.toml", "not valid TOML"),
])
def test_unreadable_files_raise_parameter_file_error(tmp_path, make, reason):
    path = make(tmp_path)
    with pytest.raises(ParameterFileError, match=reason) as info:
        load_params(path)
    assert str(path) in str(info.value)


def test_unreadable_permissions_raise_parameter_file_error(tmp_path):
    import os

    path = save_params(grub(), tmp_path / "locked.toml")
    path.chmod(0)
    if os.access(path, os.R_OK):  # root reads anything: emulate with a path that cannot be opened
        path = tmp_path / "good.toml" / "below_a_file.toml"
        save_params(grub(), tmp_path / "good.toml")
    with pytest.raises(ParameterFileError):
        load_params(path)


@pytest.mark.parametrize("key, value, match", [
    ("gamma0_nm_per_kpa", "1e300", "gamma0_nm_per_kpa"),
    ("kd_nms_per_rad", "1e9", "kd_nms_per_rad"),
    ("q_max_rad", "100.0", "q_max_rad"),
])
def test_implausible_values_are_refused_with_the_key(tmp_path, key, value, match):
    import re

    text = re.sub(rf"^{key} = .*$", f"{key} = {value}", _good_text(tmp_path), count=1, flags=re.M)
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ParameterFileError, match=match):
        load_params(path)


def test_an_inertia_pinocchio_rejects_is_refused_at_load(tmp_path):
    import re

    text = _good_text(tmp_path)
    text = re.sub(r"^inertia_kgm2 = \[[^,\]]+,", "inertia_kgm2 = [-1e-12,", text, count=1, flags=re.M)
    assert "-1e-12" in text
    path = tmp_path / "bad_inertia.toml"
    path.write_text(text)
    with pytest.raises(ParameterFileError, match="inertia_kgm2"):
        load_params(path)


def test_model_is_built_once_per_parameter_set_and_shared():
    """params.model(): one Pinocchio model shared by the readers (controllers' dynamics, estimators,
    plant); payloads and build_model() work on copies and leave it unchanged."""
    import pickle

    import numpy as np
    import pinocchio as pin

    from nmpc_arm.control.decoupled import ArmModelTerms
    from nmpc_arm.dynamics import ArmDynamics
    from nmpc_arm.estimation.mocap import MocapEstimator
    from nmpc_arm.kinematics import with_payload
    from nmpc_arm.plant import Plant

    params = king_louie_arm()
    shared = params.model()
    assert params.model() is shared
    assert ArmDynamics(params).model is shared
    assert ArmModelTerms(params).model is shared
    assert MocapEstimator(params).model is shared
    assert params.build_model() is not shared
    assert king_louie_arm().model() is not shared  # another parameter set, its own model

    q = np.linspace(-0.5, 0.6, params.n_joints)
    g_before = pin.computeGeneralizedGravity(shared, shared.createData(), q).copy()
    loaded = with_payload(shared, 0.5)
    plant = Plant(params)
    plant.set_payload(0.5)
    dyn = ArmDynamics(params, payload_kg=0.5)
    assert loaded is not shared and dyn.model is not shared
    np.testing.assert_array_equal(pin.computeGeneralizedGravity(shared, shared.createData(), q), g_before)
    assert not np.allclose(plant.gravity_torque(q), g_before)  # the plant's copy carries the payload
    np.testing.assert_allclose(plant.gravity_torque(q), dyn.gravity_torque(q), rtol=0, atol=1e-12)
    plant.release_payload()
    np.testing.assert_array_equal(plant.gravity_torque(q), g_before)

    again = pickle.loads(pickle.dumps(params))  # the cached model is not part of the state
    assert again == params and again.model() is not shared


def test_actuated_limits_are_the_actuated_joints_limits():
    """The cached per-step goal check's limits: each actuated joint's own (q_min, q_max), read only."""
    params = king_louie_arm()
    lo, hi = params.actuated_q_limits_rad
    q_min, q_max = params.q_limits_rad
    idx = list(params.actuated_indices)
    assert len(idx) < params.n_joints  # the passive joint is left out
    np.testing.assert_array_equal(lo, q_min[idx])
    np.testing.assert_array_equal(hi, q_max[idx])
    with pytest.raises(ValueError):
        lo[0] = 0.0
