"""Experiments in very short forms: results carry the DESIGN keys, plots are written, and the figures
have the properties the protocols define (goal reached, RP finite and >= 0, counts within trials)."""

from __future__ import annotations

import json
import math

import numpy as np
import pinocchio as pin
import pytest

from nmpc_arm import cli
from nmpc_arm.errors import ParameterError
from nmpc_arm.experiments import plots, report
from nmpc_arm.experiments.compare import CompareConfig, run_compare
from nmpc_arm.experiments.multi_step import MultiStepConfig, run_multi_step
from nmpc_arm.experiments.pick_place import PickPlaceConfig, run_pick_place
from nmpc_arm.experiments.repeatability import RepeatabilityConfig, run_repeatability
from nmpc_arm.experiments.setup import (
    ARM_POSES_DEG,
    CONTROLLER_NAMES,
    make_controller,
    model_params,
    pose_rad,
    settled_configuration,
)
from nmpc_arm.experiments.step_series import StepSeriesConfig, run_step_series
from nmpc_arm.params import grub, king_louie_arm
from nmpc_arm.results import write_results

STEP_KEYS = {"from_deg", "to_deg", "rise_time_s", "settling_time_s", "overshoot_pct"}


@pytest.fixture(scope="module")
def arm():
    true = king_louie_arm()
    return true, model_params("identified", true)[0]


def _roundtrip(tmp_path, payload, params="king_louie_arm"):
    path = tmp_path / "r.json"
    write_results(path, payload, params, 0)
    doc = json.loads(path.read_text())
    assert {"params", "seed", "versions"} <= doc.keys()
    return doc


def test_identified_model_is_the_committed_sysid_result_not_the_truth(arm):
    true, model = arm
    assert model.n_joints == true.n_joints
    # sysid estimates differ from the truth by noise: not bit-identical, but within 30 % (gross check).
    a = np.array([j.kd_nms_per_rad for j in true.joints])
    b = np.array([j.kd_nms_per_rad for j in model.joints])
    assert not np.array_equal(a, b)
    np.testing.assert_allclose(b, a, rtol=0.3)


def test_unknown_names_raise_naming_the_value(arm):
    with pytest.raises(ParameterError, match="lqr"):
        make_controller("lqr", arm[0])
    with pytest.raises(ParameterError, match="no_such.toml"):
        model_params("no_such.toml", arm[0])


def test_test_poses_are_within_limits_and_in_front(arm):
    true = arm[0]
    model = true.build_model()
    data = model.createData()
    for name in ARM_POSES_DEG:
        q = settled_configuration(true, pose_rad(name))
        # passive joint: its stiffness torque balances gravity (pinocchio gravity vector), 1e-9 N·m
        g = pin.computeGeneralizedGravity(model, data, q)
        assert abs(true.joints[0].stiffness_nm_per_rad(q[0]) * q[0] + g[0]) < 1e-9
        pin.framesForwardKinematics(model, data, q)
        assert data.oMf[model.getFrameId("ee")].translation[0] > 0.3  # in front of the torso [m]
        lo, hi = true.q_limits_rad
        assert np.all((q >= lo) & (q <= hi))


def test_step_series_grub_short(tmp_path):
    p = grub()
    config = StepSeriesConfig(controllers=("four-state", "two-state"), goals_deg=(30.0, 0.0), hold_s=2.0)
    payload, logs = run_step_series(config, p, p, seed=1)
    doc = _roundtrip(tmp_path, payload, "grub")
    assert {"controller", "steps", "mean"} <= doc.keys()
    assert doc["controller"] == "four-state" and len(doc["steps"]) == 2
    for res in doc["by_controller"].values():
        for s in res["steps"]:
            assert STEP_KEYS <= s.keys()
            # each 30° step passes 90 % of the way within the 2 s hold (rise time defined), overshoot >= 0
            assert s["rise_time_s"] is not None and 0.0 < s["rise_time_s"] < 2.0
            assert s["overshoot_pct"] >= 0.0
    png = plots.plot_step_series(logs, tmp_path / "fig8.png")
    assert png.stat().st_size > 5000
    assert "paper (hardware) four-state" in report.step_series_table(payload)


@pytest.mark.slow
def test_multi_step_coupled_nmpc_reaches_the_gravity_loaded_pose(tmp_path, arm):
    true, model = arm
    config = MultiStepConfig(controllers=("nmpc-rti",), duration_s=2.5)
    payload, logs = run_multi_step(config, true, model)
    doc = _roundtrip(tmp_path, payload)
    assert len(doc["joints"]) == true.n_actuated
    # every actuated joint within 1.5° of its goal after 2.5 s (identified model, mocap estimator)
    for j in doc["joints"]:
        assert abs(j["steady_state_error_deg"]) < 1.5, j
    assert doc["ee_error_cm"] < 3.0
    assert plots.plot_multi_step(logs, tmp_path / "fig9.png").stat().st_size > 5000


def test_repeatability_short(tmp_path, arm):
    true, model = arm
    config = RepeatabilityConfig(controller="four-state-gff", poses=("pose1",), trials=2, hold_s=1.5)
    payload, logs = run_repeatability(config, true, model, seed=3)
    doc = _roundtrip(tmp_path, payload)
    assert doc["controller"] == "four-state-gff"
    (pose,) = doc["poses"]
    assert {"pose", "trials", "rp_cm"} <= pose.keys() and pose["trials"] == 2
    assert math.isfinite(pose["rp_cm"]) and pose["rp_cm"] >= 0.0
    assert pose["accuracy_cm"] >= 0.0
    # different seeds give different noise, hence (slightly) different attained points
    pts = np.array(pose["points_m"])
    assert len(logs["pose1"]) == 2 and np.linalg.norm(pts[0] - pts[1]) > 0.0
    assert plots.plot_repeatability({"four-state-gff": payload}, tmp_path / "rp.png").exists()


def test_pick_place_short(tmp_path, arm):
    true, model = arm
    config = PickPlaceConfig(controller="four-state", trials=2, sweep_kg=(0.5,), approach_s=1.0, carry_s=1.0)
    payload, logs = run_pick_place(config, true, model, seed=2)
    doc = _roundtrip(tmp_path, payload)
    assert {"controller", "payload_kg", "trials", "picked", "placed", "placement_error_cm"} <= doc.keys()
    for r in [doc, *doc["sweep"]]:
        assert 0 <= r["placed"] <= r["picked"] <= r["trials"]
        assert len(r["placement_error_cm"]) == r["trials"]
        assert all(e >= 0.0 for e in r["placement_error_cm"])
    # the payload was attached and released as scheduled (runner log)
    mass = logs[0]["payload_kg"]
    assert mass.max() == pytest.approx(0.2, abs=1e-12) and mass[-1] == 0.0
    png = plots.plot_pick_place({"four-state": logs[0]}, true, doc["pick_point_m"], doc["place_point_m"], 5.0,
                                tmp_path / "pp.png")
    assert png.exists()


def test_compare_structure_table_and_plots(tmp_path, arm):
    """The comparison's structure on two fast controllers (the demo's coupled NMPC runs in make demo)."""
    true, model = arm
    config = CompareConfig(decoupled="four-state", coupled="four-state-gff", multi_step_s=0.6, trials=2,
                           hold_s=0.4, pick_trials=1, sweep_kg=(0.0,), pick_approach_s=0.4, pick_carry_s=0.4)
    payload, table = run_compare(config, true, model, out_dir=tmp_path)
    doc = _roundtrip(tmp_path, payload)
    for side in ("decoupled", "coupled"):
        s = doc[side]
        assert {"multi_step", "gravity_poses", "repeatability", "pick_place", "solve_time"} <= s.keys()
        assert {"controller", "poses"} <= s["repeatability"].keys()
        assert s["pick_place"]["placed"] <= s["pick_place"]["trials"]
        assert 0.0 < s["solve_time"]["mean_ms"] <= s["solve_time"]["max_ms"]
    for name in ("compare.md", "multi_step.png", "repeatability.png", "pick_place.png", "solve_times.png"):
        assert (tmp_path / name).stat().st_size > 0, name
    assert "decoupled (four-state)" in table and "coupled (four-state-gff)" in table


def test_cli_lists_every_experiment_subcommand():
    parser = cli.build_parser()
    text = parser.format_help()
    for name in ("compare", "step-series", "multi-step", "repeatability", "pick-place", "bench"):
        assert name in text
    assert set(CONTROLLER_NAMES) >= {"two-state", "four-state", "nmpc", "nmpc-rti"}


def test_cli_rejects_bad_controller_name(capsys):
    assert cli.main(["compare", "--coupled", "lqr"]) == 2
    assert "lqr" in capsys.readouterr().err
