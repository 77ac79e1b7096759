"""URDF export: the committed files are current, load in yourdfpy and Pinocchio, and describe the same
kinematics and inertias as ArmParams.build_model."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import yourdfpy

from nmpc_arm.cli import main
from nmpc_arm.params import grub, king_louie_arm, save_params
from nmpc_arm.urdf import arm_urdf, write_urdf

REPO_URDF = Path(__file__).resolve().parents[1] / "urdf"
PRESETS = {"grub": grub, "king_louie_arm": king_louie_arm}


@pytest.fixture(scope="module")
def written(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("urdf")
    assert main(["urdf", "--dir", str(out)]) == 0
    return out


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_committed_urdf_is_current(written, name):
    assert (written / f"{name}.urdf").read_text() == (REPO_URDF / f"{name}.urdf").read_text(), (
        f"urdf/{name}.urdf is stale: run `nmpc-arm urdf`")
    assert (written / f"{name}.urdf").read_text() == arm_urdf(PRESETS[name]())


def test_command_with_params_file_writes_one(tmp_path):
    toml = save_params(grub(), tmp_path / "g.toml")
    out = tmp_path / "out"
    assert main(["urdf", "--params", str(toml), "--dir", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["grub.urdf"]
    assert (out / "grub.urdf").read_text() == arm_urdf(grub())


def _random_states(params, rng: np.random.Generator, count: int):
    """(q within the joint limits [rad], v [rad/s], a [rad/s²]) samples."""
    lo, hi = params.q_limits_rad
    n = params.n_joints
    for _ in range(count):
        yield rng.uniform(lo, hi), rng.normal(0.0, 1.0, n), rng.normal(0.0, 3.0, n)


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_pinocchio_urdf_matches_build_model(name):
    params = PRESETS[name]()
    ref = params.build_model()
    urdf = pin.buildModelFromUrdf(str(REPO_URDF / f"{name}.urdf"))
    assert [urdf.names[i] for i in range(1, urdf.njoints)] == list(params.joint_names)
    np.testing.assert_allclose(urdf.gravity.linear, ref.gravity.linear, rtol=0, atol=0)
    qmin, qmax = params.q_limits_rad
    np.testing.assert_allclose(urdf.lowerPositionLimit, qmin, rtol=0, atol=1e-11)
    np.testing.assert_allclose(urdf.upperPositionLimit, qmax, rtol=0, atol=1e-11)
    np.testing.assert_allclose(urdf.damping, [j.kd_nms_per_rad for j in params.joints], rtol=0, atol=0)

    frames = [f"link{i + 1}" for i in range(params.n_joints)] + ["ee"]
    ud, rd = urdf.createData(), ref.createData()
    for q, v, a in _random_states(params, np.random.default_rng(2), 20):
        pin.framesForwardKinematics(urdf, ud, q)
        pin.framesForwardKinematics(ref, rd, q)
        for f in frames:
            got, want = ud.oMf[urdf.getFrameId(f)], rd.oMf[ref.getFrameId(f)]
            np.testing.assert_allclose(got.translation, want.translation, rtol=0, atol=1e-9, err_msg=f)
            np.testing.assert_allclose(got.rotation, want.rotation, rtol=0, atol=1e-9, err_msg=f)
        tau_ref = pin.rnea(ref, rd, q, v, a)
        np.testing.assert_allclose(pin.rnea(urdf, ud, q, v, a), tau_ref, rtol=0, atol=1e-9)
        np.testing.assert_allclose(pin.crba(urdf, ud, q), pin.crba(ref, rd, q), rtol=0, atol=1e-10)


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_yourdfpy_loads_and_agrees(name):
    params = PRESETS[name]()
    robot = yourdfpy.URDF.load(str(REPO_URDF / f"{name}.urdf"), build_scene_graph=True, load_meshes=False)
    assert robot.validate()
    assert list(robot.actuated_joint_names) == list(params.joint_names)
    for i in range(params.n_joints):
        assert robot.link_map[f"link{i + 1}"].visuals, f"link{i + 1} has nothing to draw"
    ref = params.build_model()
    rd = ref.createData()
    for q, _, _ in _random_states(params, np.random.default_rng(3), 10):
        robot.update_cfg(q)
        pin.framesForwardKinematics(ref, rd, q)
        for f in [f"link{i + 1}" for i in range(params.n_joints)] + ["ee"]:
            want = rd.oMf[ref.getFrameId(f)].homogeneous
            np.testing.assert_allclose(robot.get_transform(f, "base"), want, rtol=0, atol=1e-9, err_msg=f)


def test_rod_visual_spans_link_from_joint_axis():
    """The grub's cylinder: length = a = 0.35 m, centred half-way back towards the joint axis."""
    robot = yourdfpy.URDF.load(str(REPO_URDF / "grub.urdf"), load_meshes=False)
    (visual,) = robot.link_map["link1"].visuals
    assert visual.geometry.cylinder.length == pytest.approx(0.35, abs=1e-12)
    assert visual.geometry.cylinder.radius == pytest.approx(0.06, abs=1e-12)  # rod_along_row(..., 0.06)
    axis_z = visual.origin[:3, 2]  # the cylinder's axis in link1's frame
    np.testing.assert_allclose(np.abs(axis_z), [1.0, 0.0, 0.0], rtol=0, atol=1e-11)
    np.testing.assert_allclose(visual.origin[:3, 3], [-0.175, 0.0, 0.0], rtol=0, atol=1e-12)


def test_write_urdf_creates_folders(tmp_path):
    path = write_urdf(king_louie_arm(), tmp_path / "a" / "b" / "arm.urdf")
    assert path.read_text() == arm_urdf(king_louie_arm())
