"""Experiments in very short forms: results carry the DESIGN keys, plots are written, and the figures
have the properties the protocols define (goal reached, RP finite and >= 0, counts within trials)."""

from __future__ import annotations

import json
import math

import numpy as np
import pinocchio as pin
import pytest

from nmpc_arm import cli
from nmpc_arm.commands.experiments import controller_columns
from nmpc_arm.control.registry import controller_names, make_controller
from nmpc_arm.errors import ParameterError
from nmpc_arm.experiments import plots, report
from nmpc_arm.experiments.compare import CompareConfig, controller_kind, run_compare
from nmpc_arm.experiments.multi_step import MultiStepConfig, run_multi_step
from nmpc_arm.experiments.pick_place import PickPlaceConfig, run_pick_place
from nmpc_arm.experiments.repeatability import RepeatabilityConfig, run_repeatability
from nmpc_arm.experiments.setup import ARM_POSES_DEG, pose_rad, settled_configuration
from nmpc_arm.experiments.step_series import StepSeriesConfig, run_step_series
from nmpc_arm.models import controller_models, model_params
from nmpc_arm.params import grub, king_louie_arm
from nmpc_arm.results import write_results

STEP_KEYS = {"from_deg", "to_deg", "rise_time_s", "settling_time_s", "overshoot_pct"}


def _roundtrip(tmp_path, payload, params="king_louie_arm"):
    path = tmp_path / "r.json"
    write_results(path, payload, params, 0)
    doc = json.loads(path.read_text())
    assert {"params", "seed", "versions"} <= doc.keys()
    return doc


def test_identified_model_is_the_committed_sysid_result_not_the_truth(arm_models):
    true, models = arm_models
    model = models.for_controller("nmpc")
    assert model.n_joints == true.n_joints
    # sysid estimates differ from the truth by noise: not bit-identical, but within sysid's 3 % bound.
    a = np.array([j.kd_nms_per_rad for j in true.joints])
    b = np.array([j.kd_nms_per_rad for j in model.joints])
    assert not np.array_equal(a, b)
    np.testing.assert_allclose(b, a, rtol=0.03)


def test_identified_models_pick_each_controllers_form():
    """'identified' resolves per controller (nmpc_arm/models.py): the paper's two-state MPC on the
    linear impedance form, four-state on the decoupled form (both without gravity, gravity absorbed),
    the coupled controllers, the -do variants and the estimator on the coupled form."""
    from nmpc_arm.models import MODEL_FORMS, model_form

    for true in (grub(), king_louie_arm()):
        models = controller_models("identified", true)
        assert set(models.by_form) == set(MODEL_FORMS)
        two, four = models.for_controller("two-state"), models.for_controller("four-state")
        assert two.name == f"{true.name}_identified_impedance" and two.gravity_m_s2 == (0.0, 0.0, 0.0)
        assert all(j.k_stiff_quad_nm_per_rad3 == 0.0 for j in two.actuated_joints())
        assert four.name == f"{true.name}_identified_decoupled" and four.gravity_m_s2 == (0.0, 0.0, 0.0)
        assert models.for_controller("two-state-torque") is four
        for name in ("nmpc", "nmpc-rti", "four-state-gff", "four-state-do", "nmpc-rti-do"):
            assert models.for_controller(name) is models.estimator()
        assert models.estimator().gravity_m_s2 == true.gravity_m_s2
        assert models.estimator() == model_params("identified", true)[0]
        # the per-joint forms keep the geometry and link bodies (the inertia M(q)_ii) of the arm
        assert four.dh == true.dh and four.links == true.links
    assert model_form("nmpc") == "coupled" and model_form("two-state") == "impedance"
    truth = controller_models("truth", grub())
    assert truth.for_controller("four-state") is truth.estimator()


def test_experiments_build_the_estimator_from_identified_parameters(monkeypatch):
    """The grub's EKF is built from the identified coupled-form parameters for every controller, never
    from the plant's truth (issue 11)."""
    import nmpc_arm.experiments.setup as setup

    built = []
    real = setup.default_estimator
    def recording(params, *args, **kw):
        built.append(params)
        return real(params, *args, **kw)

    monkeypatch.setattr(setup, "default_estimator", recording)
    p = grub()
    models = controller_models("identified", p)
    config = StepSeriesConfig(controllers=("two-state", "four-state"), goals_deg=(10.0,), hold_s=0.2)
    run_step_series(config, p, models, seed=0)
    assert len(built) == 2 and all(b == models.estimator() and b != p for b in built)


def test_unknown_names_raise_naming_the_value(arm_models):
    with pytest.raises(ParameterError, match="lqr"):
        make_controller("lqr", arm_models[0])
    with pytest.raises(ParameterError, match="no_such.toml"):
        model_params("no_such.toml", arm_models[0])


def test_test_poses_are_within_limits_and_in_front(arm_models):
    true = arm_models[0]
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
def test_multi_step_coupled_nmpc_reaches_the_gravity_loaded_pose(tmp_path, arm_models):
    true, model = arm_models
    config = MultiStepConfig(controllers=("nmpc-rti",), duration_s=2.5)
    payload, logs = run_multi_step(config, true, model)
    doc = _roundtrip(tmp_path, payload)
    assert len(doc["joints"]) == true.n_actuated
    # every actuated joint within 1.5° of its goal after 2.5 s (identified model, mocap estimator)
    for j in doc["joints"]:
        assert abs(j["steady_state_error_deg"]) < 1.5, j
    assert doc["ee_error_cm"] < 3.0
    assert plots.plot_multi_step(logs, tmp_path / "fig9.png").stat().st_size > 5000


def test_repeatability_short(tmp_path, arm_models):
    true, model = arm_models
    config = RepeatabilityConfig(controller="four-state-gff", poses=("pose1",), trials=2, hold_s=1.5)
    payload, logs = run_repeatability(config, true, model, seed=3)
    doc = _roundtrip(tmp_path, payload)
    assert doc["controller"] == "four-state-gff"
    (pose,) = doc["poses"]
    assert {"pose", "trials", "rp_cm", "rp998_fitted_cm", "rp998_empirical_cm"} <= pose.keys()
    assert pose["trials"] == 2 and pose["protocol"] == "independent"
    assert math.isfinite(pose["rp_cm"]) and pose["rp_cm"] >= 0.0
    assert pose["rp998_fitted_cm"] is None   # a 3-D covariance needs four points
    assert pose["accuracy_cm"] >= 0.0
    # different seeds give different noise, hence (slightly) different attained points
    pts = np.array(pose["points_m"])
    assert len(logs["pose1"]) == 2 and np.linalg.norm(pts[0] - pts[1]) > 0.0
    assert plots.plot_repeatability({"four-state-gff": payload}, tmp_path / "rp.png").exists()
    assert "99.8 % radius" in report.repeatability_table([payload])


def test_repeatability_continuous_protocol_is_one_run_there_and_back(tmp_path, arm_models):
    """The paper's protocol: one run per pose, the arm commanded to the pose and back to q = 0 `trials`
    times; each attained point is the state at the end of a hold at the pose, so it is the run's
    end-effector position at that tick, and the arm has left the pose in between."""
    from nmpc_arm.kinematics import ee_position

    true, model = arm_models
    config = RepeatabilityConfig(controller="four-state-gff", poses=("pose1",), trials=4, hold_s=0.5,
                                 return_s=0.4, protocol="both")
    payload, logs = run_repeatability(config, true, model, seed=3)
    (pose,) = payload["poses"]
    assert list(pose["by_protocol"]) == ["independent", "continuous"] and pose["protocol"] == "independent"
    cont = pose["by_protocol"]["continuous"]
    assert cont["trials"] == 4 and len(logs["pose1"]) == 4 + 1   # four independent runs, one continuous
    run = logs["pose1"][-1]
    t, q = run["t_s"], run["q_true_rad"]
    assert t[-1] == pytest.approx(4 * 0.9 - 0.4 - 1 / 300, abs=1e-9)
    kin = true.build_model()
    for k in range(4):
        tick = int(np.searchsorted(t, k * 0.9 + 0.5 - 1e-9))
        np.testing.assert_allclose(cont["points_m"][k], ee_position(kin, q[min(tick, len(t) - 1)]), atol=1e-12)
    mid = int(np.searchsorted(t, 0.9 - 1e-9))   # back at the initial pose's goal before the 2nd reach
    assert np.linalg.norm(ee_position(kin, q[mid]) - cont["points_m"][0]) > 0.05
    for f in (cont, pose["by_protocol"]["independent"]):
        assert f["rp998_fitted_cm"] > 0.0 and f["rp998_empirical_cm"] > 0.0 and f["rp_cm"] > 0.0
    _roundtrip(tmp_path, payload)


def test_rp_is_of_the_plants_own_end_effector_where_it_logs_one():
    """The attained points are the plant's true end effector (log 'ee_true_m') where the plant knows more
    than the joint angles. Four logged points 3, 3, 1, 1 cm from their barycentre (joint angles all the
    same): RP = mean + 3·std = 2 + 3·√(4/3) = 2 + 2√3 cm by hand; without the column (the ideal plant's NaN)
    they are the forward kinematics of the four equal angle rows: RP 0."""
    from nmpc_arm.experiments.repeatability import spread_figures
    from nmpc_arm.kinematics import ee_position
    from nmpc_arm.study.kinds import attained_points

    arm = king_louie_arm()
    offset = np.array([0.3, -0.1, 0.5])
    ee = offset + 0.01 * np.array([[3.0, 0, 0], [-3.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0]])
    log = {"t_s": np.arange(4) / 300.0, "q_true_rad": np.tile(np.radians([0.0, 40, 15, 10, 50, 10]), (4, 1)),
           "ee_true_m": ee}
    pts = attained_points(log, arm, range(4))
    np.testing.assert_array_equal(pts, ee)
    assert spread_figures(pts, offset)["rp_cm"] == pytest.approx(2.0 + 2.0 * math.sqrt(3.0), abs=1e-9)
    ideal = attained_points({**log, "ee_true_m": np.full((4, 3), np.nan)}, arm, range(4))
    kin = arm.build_model()
    np.testing.assert_array_equal(ideal, [ee_position(kin, q) for q in log["q_true_rad"]])
    assert spread_figures(ideal, offset)["rp_cm"] == pytest.approx(0.0, abs=1e-9)


def test_a_hardware_repeatability_trial_reports_the_plants_end_effector():
    """On the hardware plant the trial's attained point is the plant's end effector at the last tick, which
    its kinematic errors, base sway and bending put > 5 mm from the forward kinematics of the angles."""
    from nmpc_arm.actuator import with_profile
    from nmpc_arm.kinematics import ee_position
    from nmpc_arm.study.spec import Trial
    from nmpc_arm.study.trial import run_trial

    arm = with_profile(king_louie_arm(), "hardware")
    res = run_trial(Trial("repeatability", "four-state", params=arm, plant="hardware", seed=1,
                          options={"pose": "pose1", "hold_s": 0.3, "oracle": True, "command_delay": "none"}),
                    keep_log=True)
    assert res.status == "ok", res.record["error"]
    point = np.array([res.record[f"metric.ee_{a}_m"] for a in "xyz"])
    np.testing.assert_array_equal(point, res.log["ee_true_m"][-1])
    assert np.linalg.norm(point - ee_position(arm.build_model(), res.log["q_true_rad"][-1])) > 5e-3


def test_pick_place_short(tmp_path, arm_models):
    true, model = arm_models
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


def _tiny_compare(controllers, **kw) -> CompareConfig:
    return CompareConfig(controllers=controllers, multi_step_s=0.6, trials=2, hold_s=0.4, pick_trials=1,
                         sweep_kg=(0.0,), pick_approach_s=0.4, pick_carry_s=0.4, **kw)


def test_compare_columns_json_shape_table_and_plots(tmp_path, arm_models):
    """Three fast decoupled controllers as columns: DESIGN's {"decoupled", "coupled"} keys (the named
    decoupled one, no coupled one compared) plus by_controller with all three, in order."""
    true, model = arm_models
    names = ("four-state", "four-state-gff", "four-state-do")
    payload, table = run_compare(_tiny_compare(names, decoupled="four-state-gff"), true, model, out_dir=tmp_path)
    doc = _roundtrip(tmp_path, payload)
    assert list(doc["by_controller"]) == list(names) and doc["controllers"] == list(names)
    assert payload["decoupled"] is payload["by_controller"]["four-state-gff"]
    assert doc["decoupled"]["controller"] == "four-state-gff" and doc["coupled"] is None
    for name, s in doc["by_controller"].items():
        assert s["controller"] == name and s["kind"] == "decoupled"
        assert {"multi_step", "gravity_poses", "repeatability", "pick_place", "solve_time"} <= s.keys()
        assert {"controller", "poses"} <= s["repeatability"].keys()
        assert s["pick_place"]["placed"] <= s["pick_place"]["trials"]
        assert 0.0 < s["solve_time"]["mean_ms"] <= s["solve_time"]["max_ms"]
    for name in ("compare.md", "multi_step.png", "repeatability.png", "pick_place.png", "solve_times.png"):
        assert (tmp_path / name).stat().st_size > 0, name
    header, rule, *rows = table.splitlines()
    assert header == "| figure | " + " | ".join(f"decoupled ({n})" for n in names) + " |"
    # every row has one cell per controller; the ee-error row carries each controller's own figure
    assert all(r.count("|") == len(names) + 2 for r in rows)
    ee_row = next(r for r in rows if r.startswith("| multi-step: end-effector error"))
    cells = [c.strip() for c in ee_row.strip("|").split("|")]
    assert cells[1:] == [report.fmt(doc["by_controller"][n]["multi_step"]["ee_error_cm"]) for n in names]


def test_compare_config_defaults_kinds_and_bad_names():
    config = CompareConfig()
    assert config.controllers == ("four-state", "nmpc-rti", "four-state-do", "nmpc-rti-do")
    # the coupled key is the registry's default coupled controller, the offset-free RTI (issue 13)
    assert (config.column("decoupled"), config.column("coupled")) == ("four-state", "nmpc-rti-do")
    assert CompareConfig.full().controllers == config.controllers
    assert [controller_kind(n) for n in controller_names()] == ["decoupled", "decoupled", "decoupled", "decoupled",
                                                              "coupled", "coupled", "coupled", "coupled",
                                                              "decoupled", "coupled", "coupled", "coupled", "coupled"]
    with pytest.raises(ParameterError, match="lqr"):
        CompareConfig(controllers=("four-state", "lqr"))
    with pytest.raises(ParameterError, match="each name once"):
        CompareConfig(controllers=("four-state", "four-state"))
    with pytest.raises(ParameterError, match="nmpc"):  # named as 'coupled' but not among the columns
        CompareConfig(controllers=("four-state",), coupled="nmpc")
    with pytest.raises(ParameterError, match="four-state-gff"):  # a decoupled MPC is not a coupled column
        CompareConfig(controllers=("four-state", "four-state-gff"), coupled="four-state-gff")


def test_every_experiment_defaults_to_the_ideal_plant_and_the_auto_command_delay():
    """`--plant ideal` (until the hardware profile is calibrated: commands/_common.DEFAULT_PLANT) and
    `--command-delay auto` by default for every experiment command, the robot process included; `bench`
    stays on the ideal plant (a solve-time benchmark) and sysid identifies the ideal profile by
    default; 'auto' is the solve time on the hardware plant and no delay on the ideal one; each experiment
    config hands the delay to its trials, and a trial's run applies it (the log records it); bad values name
    the allowed ones."""
    from nmpc_arm.actuator import with_profile
    from nmpc_arm.commands._common import experiment_config
    from nmpc_arm.experiments.multi_step import multi_step_trials
    from nmpc_arm.experiments.repeatability import repeatability_trials
    from nmpc_arm.experiments.setup import TrialSpec, run_trial
    from nmpc_arm.runner import GoalSchedule
    from nmpc_arm.study.kinds import kind_options

    parser = cli.build_parser()
    for name in ("compare", "step-series", "multi-step", "repeatability", "pick-place"):
        args = parser.parse_args([name])
        assert (args.plant, args.command_delay) == ("ideal", "auto"), name
    # the robustness ensemble's delay and drift exist only on the hardware plant
    assert (parser.parse_args(["robustness"]).plant, parser.parse_args(["robustness"]).command_delay) == (
        "hardware", "auto")
    assert parser.parse_args(["realtime"]).plant == parser.parse_args(["robot-sim"]).plant == "ideal"
    assert parser.parse_args(["bench"]).plant == "ideal"
    assert parser.parse_args(["sysid"]).profile == "ideal"
    assert not hasattr(parser.parse_args(["realtime"]), "command_delay")  # wall clock: its delays are real
    args = parser.parse_args(["repeatability", "--command-delay", "period"])
    config = experiment_config(args, RepeatabilityConfig, "four-state")
    arm = king_louie_arm()
    assert {t.get("options.command_delay") for t in repeatability_trials(config, arm, arm)} == {"period"}
    ms = experiment_config(parser.parse_args(["multi-step"]), MultiStepConfig, ("four-state",))
    assert [t.get("options.command_delay") for t in multi_step_trials(ms, arm, arm)] == ["auto"]
    with pytest.raises(SystemExit):
        parser.parse_args(["repeatability", "--command-delay", "late"])
    with pytest.raises(ParameterError, match="command_delay.*solve_time"):
        kind_options("repeatability", {"command_delay": "late"})
    g = grub()
    log = run_trial(g, make_controller("four-state", g), TrialSpec(GoalSchedule.constant([0.2]), 0.05, oracle=True,
                                                                   command_delay="period"))
    assert str(log["command_delay"]) == "period"
    for params, applied in ((g, "none"), (with_profile(g, "hardware"), "solve_time")):
        log = run_trial(params, make_controller("four-state", g), TrialSpec(GoalSchedule.constant([0.2]), 0.02,
                                                                            oracle=True))
        assert str(log["command_delay"]) == applied


def test_compare_cli_columns():
    parser = cli.build_parser()

    def columns(*argv):
        return controller_columns(parser.parse_args(["compare", *argv]))

    assert columns() == ("four-state", "nmpc-rti", "four-state-do", "nmpc-rti-do")
    assert columns("--coupled", "nmpc") == ("four-state", "nmpc")  # the old two-column comparison
    assert columns("--decoupled", "two-state") == ("two-state", "nmpc-rti-do")  # the default coupled one
    assert columns("--decoupled", "four-state-gff", "--coupled", "nmpc") == ("four-state-gff", "nmpc")
    assert columns("--controllers", "nmpc-rti", "two-state") == ("nmpc-rti", "two-state")
    assert columns("--controllers", "nmpc-rti", "--decoupled", "two-state") == ("two-state", "nmpc-rti")


@pytest.mark.slow
def test_compare_default_columns_observer_removes_the_gravity_and_payload_offsets(arm_models):
    """The demo's four columns, short runs: with the disturbance observer both MPCs hold the gravity-loaded
    pose within 1° and carry the unknown 0.2 kg payload into the 5 cm bucket; without it, the gravity-free
    four-state MPC is more than 3° off and the RTI NMPC misses the bucket (the author's 0.2 kg runs: 27 cm
    and 6.5–7 cm). Thresholds are the protocols' radii, not fitted to this run."""
    true, model = arm_models
    config = CompareConfig(multi_step_s=0.5, trials=1, hold_s=3.0, pick_trials=1, sweep_kg=(),
                           pick_approach_s=2.5, pick_carry_s=3.0)
    payload, table = run_compare(config, true, model, seed=0)
    by = payload["by_controller"]
    # the coupled key is the registry's default coupled controller, the offset-free RTI (issue 13)
    assert payload["decoupled"] is by["four-state"] and payload["coupled"] is by["nmpc-rti-do"]
    for name in ("four-state-do", "nmpc-rti-do"):
        assert max(g["max_abs_error_deg"] for g in by[name]["gravity_poses"]) < 1.0, name
        assert by[name]["pick_place"]["placed"] == 1, by[name]["pick_place"]
    assert max(g["max_abs_error_deg"] for g in by["four-state"]["gravity_poses"]) > 3.0
    assert by["nmpc-rti"]["pick_place"]["placement_error_cm"][0] > 5.0
    assert table.splitlines()[0].count("|") == 6


def test_cli_lists_every_experiment_subcommand():
    parser = cli.build_parser()
    text = parser.format_help()
    for name in ("compare", "step-series", "multi-step", "repeatability", "pick-place", "robustness", "bench"):
        assert name in text
    assert set(controller_names()) >= {"two-state", "four-state", "nmpc", "nmpc-rti"}


def test_cli_rejects_bad_controller_name(capsys):
    assert cli.main(["compare", "--coupled", "lqr"]) == 2
    assert "lqr" in capsys.readouterr().err


def test_two_state_torque_overshoots_far_more_than_four_state_under_aggressive_tuning():
    """The contrast of the paper's Table 1, on the grub's 30° steps through the real estimator, with the
    angle weight raised to Q = 1000 (10× the default): the two-state MPC on the torque model
    ('two-state-torque', blind to the pressure lag) overshoots more than 1.8× as much as the four-state MPC
    and above 10 % (docs/experiments.md, --full: 17.6 % vs 8.4 %). The paper's own two-state MPC (linear
    impedance, its own map) does not show it here (7.5 %), see docs/experiments.md."""
    p = grub()
    config = StepSeriesConfig(controllers=("two-state-torque", "four-state"), goals_deg=(30.0, 60.0, 30.0, 0.0),
                              hold_s=2.0, q_weight=1000.0)
    payload, _ = run_step_series(config, p, controller_models("identified", p), seed=0)
    two = payload["by_controller"]["two-state-torque"]["mean"]["overshoot_pct"]
    four = payload["by_controller"]["four-state"]["mean"]["overshoot_pct"]
    assert two > 10.0 and two > 1.8 * four, (two, four)
