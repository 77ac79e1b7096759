"""System identification: recovered ground truth on simulated experiments, and clear errors on bad data."""

import json
import math

import numpy as np
import pytest

from nmpc_arm.cli import main
from nmpc_arm.errors import NonFiniteError, ShapeError
from nmpc_arm.params import grub, king_louie_arm, load_params
from nmpc_arm.pneumatics import ArmPneumatics, joint_torque
from nmpc_arm.sysid import (
    NOISE_OFF,
    ExperimentLog,
    InsufficientExcitationError,
    SensorNoise,
    excitation,
    excite_and_log,
    fit_bladder,
    fit_joints,
    identify,
    torque_regressor,
)
from nmpc_arm.sysid.mechanics import theta_of

DT = 1.0 / 300.0


@pytest.fixture(scope="module")
def grub_log_ideal():
    return excite_and_log(grub(), 20.0, noise=NOISE_OFF, plant="ideal")


def test_regressor_reproduces_joint_torque():
    """Y(q, q̇, P0, P1) @ θ equals pneumatics.joint_torque for every preset joint (to 1e-12 N·m)."""
    rng = np.random.default_rng(1)
    q, v, p0, p1 = rng.uniform(-1.5, 1.5, 50), rng.uniform(-3, 3, 50), rng.uniform(0, 117, 50), rng.uniform(0, 117, 50)
    for joint in king_louie_arm().joints + grub().joints:
        y = torque_regressor(q, v, p0, p1)
        assert np.allclose(y @ theta_of(joint), joint_torque(joint, q, v, p0, p1), atol=1e-12, rtol=0)


def test_pressure_fit_recovers_analytic_first_order():
    """P(t) of dP/dt = -α·P + β·Pd under held steps, from the exact exponential solution: α, β to 1e-6."""
    alpha, beta = 12.0, 11.0
    pd = np.repeat([0.0, 80.0, 20.0, 100.0, 50.0, 5.0], 100)
    p = np.empty_like(pd)
    p[0] = 0.0
    for k in range(len(pd) - 1):
        p_inf = beta / alpha * pd[k]
        p[k + 1] = p_inf + (p[k] - p_inf) * math.exp(-alpha * DT)
    fit = fit_bladder(p, pd, DT)
    assert fit.alpha_ls_per_s == pytest.approx(alpha, rel=1e-6)
    assert fit.beta_ls_per_s == pytest.approx(beta, rel=1e-6)
    assert fit.alpha_per_s == pytest.approx(alpha, rel=1e-6) and fit.vaf_pct > 99.9999


def test_excitation_respects_limits_and_slew():
    params = king_louie_arm()
    pn = ArmPneumatics(params)
    lo, hi = pn.pressure_limits_kpa()
    for kind in ("steps", "prbs", "chirp", "mixed"):
        pd = excitation(params, 6.0, DT, kind=kind, seed=3)
        assert pd.shape == (1800, 10)
        assert np.all(pd >= lo - 1e-9) and np.all(pd <= hi + 1e-9)
        assert np.all(np.abs(np.diff(pd, axis=0)) <= pn.slew_kpa_per_s() * DT + 1e-9)
        assert np.all(np.abs(pd[0] - lo) <= pn.slew_kpa_per_s() * DT + 1e-9)  # starts from rest


def test_grub_noise_off_recovers_truth_within_1pct(grub_log_ideal):
    truth = grub()
    result = identify(truth, grub_log_ideal)
    rows = result.table(truth)
    assert len(rows) == 5 + 4
    for row in rows:
        assert abs(row["rel_error_pct"]) < 1.0, row
    assert result.pressures[0].vaf_pct > 99.9
    assert result.joints[0].mae_refined_rad <= result.joints[0].mae_ls_rad


def test_grub_inertia_with_gamma0_fixing_the_scale(grub_log_ideal):
    """With γ0 known (a blocked-torque bench value) the link inertia is identifiable: factor 1 within 1 %."""
    fit = fit_joints(grub(), grub_log_ideal, identify_inertia=True, fixed={"grub": ("gamma0_nm_per_kpa",)})[0]
    assert fit.value("inertia_factor") == pytest.approx(1.0, rel=0.01)
    for name in ("gamma1_nm_per_kpa", "k_stiff_nm_per_rad", "k_stiff_quad_nm_per_rad3", "kd_nms_per_rad"):
        assert fit.value(name) == pytest.approx(getattr(grub().joints[0], name), rel=0.01)


def test_grub_inertia_with_gravity_alone_is_refused(grub_log_ideal):
    """The grub's gravity torque m·g·l·sin q ≈ a linear + cubic stiffness: no scale; the regressor says so."""
    with pytest.raises(InsufficientExcitationError, match="condition number"):
        fit_joints(grub(), grub_log_ideal, identify_inertia=True, refine=False)


def test_constant_pressures_are_not_enough_excitation():
    params = grub()
    n = 600
    pd = np.full((n, 2), 40.0)
    log = ExperimentLog(np.arange(n) * DT, np.full((n, 1), 0.01) + 1e-4 * np.sin(np.arange(n))[:, None], pd.copy(), pd)
    with pytest.raises(InsufficientExcitationError, match="commanded pressure range"):
        identify(params, log)
    with pytest.raises(InsufficientExcitationError, match="grub"):
        fit_joints(params, log, refine=False)


def test_bad_logs_raise_clear_errors():
    n = 400
    t, q, p = np.arange(n) * DT, np.zeros((n, 1)), np.zeros((n, 2))
    q_nan = q.copy()
    q_nan[123, 0] = np.nan
    with pytest.raises(NonFiniteError, match="sample 123"):
        ExperimentLog(t, q_nan, p, p)
    with pytest.raises(ShapeError, match="q_rad"):
        ExperimentLog(t, q[:-1], p, p)
    with pytest.raises(ShapeError, match="p_kpa"):
        ExperimentLog(t, q, p[:, :1], p)
    with pytest.raises(InsufficientExcitationError, match="too few samples"):
        ExperimentLog(t[:50], q[:50], p[:50], p[:50])
    with pytest.raises(ShapeError, match="for 'king_louie_arm'"):
        identify(king_louie_arm(), ExperimentLog(t, q, p, p))


@pytest.mark.slow
def test_grub_default_noise_on_plant_within_3pct():
    """Real plant (PID + valve pressure loop), default sensor noise (0.2°, 0.5 kPa), 30 s: every estimate
    within 3 %. Measured worst error over seeds 0, 1, 2: 0.78, 1.52, 1.98 % (the common scale of γ, k, kd
    is fixed only by the small inertial torque; docs/sysid.md)."""
    truth = grub()
    log = excite_and_log(truth, 30.0, noise=SensorNoise(), seed=1)
    result = identify(truth, log)
    for row in result.table(truth):
        assert abs(row["rel_error_pct"]) < 3.0, row


@pytest.mark.slow
def test_arm_noise_off_on_plant_within_1pct():
    truth = king_louie_arm()
    log = excite_and_log(truth, 36.0, noise=NOISE_OFF, seed=0)
    result = identify(truth, log, max_evaluations=800)
    for row in result.table(truth):
        if row["truth"] != 0.0:
            assert abs(row["rel_error_pct"]) < 1.0, row


@pytest.mark.slow
def test_cli_writes_loadable_params_report_and_json(tmp_path):
    path = tmp_path / "sysid.json"
    rc = main(["sysid", "--params", "grub", "--seconds", "15", "--noise", "off", "--plant", "ideal",
               "--out", str(tmp_path), "--json", str(path)])
    assert rc == 0
    doc = json.loads(path.read_text())
    assert doc["params"] == "grub" and doc["max_rel_error_pct"] < 1.0
    loaded = load_params(doc["params_file"])
    assert loaded.joints[0].gamma0_nm_per_kpa == pytest.approx(0.1, rel=0.01)
    assert (tmp_path / "sysid_fit.png").stat().st_size > 0 and "| grub |" in (tmp_path / "sysid_report.md").read_text()


@pytest.mark.slow
def test_cli_fix_holds_the_named_parameter_at_the_preset_value(tmp_path):
    """--fix gamma0_nm_per_kpa: the identified γ0 is the preset's exactly (a bench value), the other
    parameters are still fitted (k0 recovered within 1 % on the noise-free ideal model); a name that is
    not a joint parameter is refused (exit 2)."""
    rc = main(["sysid", "--params", "grub", "--seconds", "15", "--noise", "off", "--plant", "ideal",
               "--fix", "gamma0_nm_per_kpa", "--out", str(tmp_path)])
    assert rc == 0
    got, preset = load_params(tmp_path / "grub_identified.toml").joints[0], grub().joints[0]
    assert got.gamma0_nm_per_kpa == preset.gamma0_nm_per_kpa
    assert got.k_stiff_nm_per_rad == pytest.approx(preset.k_stiff_nm_per_rad, rel=0.01)
    assert main(["sysid", "--params", "grub", "--model-form", "decoupled", "--plant", "ideal", "--seconds", "1",
                 "--fix", "gamma"]) == 2


# --------------------------------------------------------------------------- through the runner (plant='runner')


def test_schedule_controller_plays_rows_through_enforce():
    """Row k at tick k (time-indexed from reset), each through CommandLimits.enforce: a row within the slew
    box passes unchanged, a jump is clipped to u_prev ± slew·dt, the last row is held after the end."""
    from nmpc_arm.control.base import CommandLimits, Controller
    from nmpc_arm.signals import StateEstimate
    from nmpc_arm.sysid import ScheduleController

    params = grub()
    lim = CommandLimits.of(params, DT)
    pd = np.array([[0.0, 0.0], [0.5, 0.2], [100.0, 0.0]])
    ctrl = ScheduleController(params, pd, dt_s=DT)
    assert isinstance(ctrl, Controller)
    est = StateEstimate(2.0, np.zeros(1), np.zeros(1), np.zeros(2))
    ctrl.reset(est, np.zeros(2))
    out = [ctrl.step(2.0 + k * DT, est, np.zeros(1)).u_kpa for k in range(5)]
    np.testing.assert_allclose(out[1], pd[1], atol=1e-12)
    np.testing.assert_allclose(out[2], pd[1] + [lim.slew_per_step_kpa[0], -min(0.2, lim.slew_per_step_kpa[1])],
                               atol=1e-12)
    assert out[4][0] == pytest.approx(min(100.0, pd[1, 0] + 3 * lim.slew_per_step_kpa[0]), abs=1e-9)
    with pytest.raises(ShapeError, match="pd_kpa"):
        ScheduleController(params, np.zeros((3, 4)))


@pytest.fixture(scope="module")
def grub_run_short():
    from nmpc_arm.sysid import run_loop

    return run_loop(grub(), excitation(grub(), 4.0, DT, kind="mixed", seed=5), DT, seed=5)


def test_accel_smoother_recovers_true_angle(grub_run_short):
    """The kinematic smoother of the raw accelerometer stream (0.05 m/s² noise ≈ 0.29° per reading) against the
    simulator's true angle: RMS < 0.1°, worst < 0.3° (measured 0.03°, 0.1°); the closed-form gravity angle
    (atan2, no motion removal, what the kinematic estimator reads) is off by > 10° (r·q̈ exceeds g)."""
    from nmpc_arm.sysid.loop import accel_angles

    run = grub_run_short
    t, q = accel_angles(grub(), run)
    q_true = np.interp(t, run["t_s"], run["q_true_rad"][:, 0])
    err = np.degrees(q[:, 0] - q_true)
    assert np.sqrt(np.mean(err**2)) < 0.1 and np.abs(err).max() < 0.3
    assert np.degrees(np.abs(run["q_est_rad"][:, 0] - run["q_true_rad"][:, 0]).max()) > 10.0


def test_accel_model_is_the_estimators_specific_force():
    """AccelModel (five evaluations of the geometry) against GrubImuEstimator.specific_force (Pinocchio's
    classical acceleration of the mounting point) at random states and an off-axis mounting point."""
    from nmpc_arm.estimation.imu import GrubImuEstimator
    from nmpc_arm.sysid.accel import AccelModel

    pos = (0.03, -0.01, 0.02)
    model, imu = AccelModel.of_arm(grub(), "link1", pos), GrubImuEstimator(grub(), process_model="kinematic",
                                                                            sensor_position_m=pos)
    rng = np.random.default_rng(5)
    q, v, a = rng.uniform(-3.0, 3.0, 20), rng.uniform(-5.0, 5.0, 20), rng.uniform(-200.0, 200.0, 20)
    want = np.array([imu.specific_force(*x) for x in zip(q, v, a, strict=True)])
    np.testing.assert_allclose(model.predict(q, v, a), want, atol=1e-9 * np.abs(want).max())


def test_lowpass_keeps_the_band_and_has_no_phase():
    """accel.lowpass: a 1 Hz sine passes unchanged in amplitude and phase (zero-phase), 60 Hz is removed."""
    from nmpc_arm.errors import ParameterError
    from nmpc_arm.sysid.accel import lowpass

    t = np.arange(3000) / 300.0
    slow, fast = np.sin(2 * np.pi * 1.0 * t), np.sin(2 * np.pi * 60.0 * t)
    out = lowpass(slow + fast, 1 / 300.0, 10.0)
    np.testing.assert_allclose(out[300:-300], slow[300:-300], atol=1e-3)
    with pytest.raises(ParameterError, match="cutoff_hz"):
        lowpass(slow, 1 / 300.0, 200.0)


def test_experiment_from_runlog_uses_lab_signals(grub_run_short):
    """pd = the logged commands; p = the raw pressure stream at the ticks (error vs truth ≈ the 0.3 kPa sensor
    noise: std in 0.2..0.4 kPa, |mean| < 0.05 kPa); the accelerometer readings at the ticks, whose model at the
    true state (q̈ from the true arm's dynamics) leaves the 0.05 m/s² sensor noise; bad option names raise
    ParameterError."""
    from nmpc_arm.errors import ParameterError
    from nmpc_arm.sysid import experiment_from_runlog

    run = grub_run_short
    log = experiment_from_runlog(grub(), run)
    np.testing.assert_array_equal(log.pd_kpa, run["u_cmd_kpa"])
    err = log.p_kpa - run["p_true_kpa"]
    assert np.all(np.abs(err.mean(axis=0)) < 0.05) and np.all((0.2 < err.std(axis=0)) & (err.std(axis=0) < 0.4))
    arm, (q, v, p) = grub(), (run[k] for k in ("q_true_rad", "v_true_rad_s", "p_true_kpa"))
    import pinocchio as pin

    model, data, pn = arm.model(), arm.model().createData(), ArmPneumatics(arm)
    a = np.array([pin.aba(model, data, q[k], v[k], pn.torque(q[k], v[k], p[k]))[0] for k in range(len(q))])
    f_err = log.accel.f_m_s2 - log.accel.model.predict(q[:, 0], v[:, 0], a)
    assert log.accel.joint == 0 and np.all((0.03 < f_err.std(axis=0)) & (f_err.std(axis=0) < 0.06))
    assert experiment_from_runlog(grub(), run, angles="estimate").accel is None
    with pytest.raises(ParameterError, match="angles"):
        experiment_from_runlog(grub(), run, angles="filtered")
    with pytest.raises(ParameterError, match="noise"):
        excite_and_log(grub(), 2.0, noise=SensorNoise(), plant="runner")


@pytest.mark.slow
def test_grub_through_runner_default_sensors_within_3pct():
    """The real loop (runner, default sensors: pressure 0.3 kPa, accelerometers 0.05 m/s²), fitted on commands,
    the raw pressure stream and the raw accelerometer readings (sysid/accel.py), 40 s: every estimate within
    3 % (seed 0; the common scale of γ, k, kd is the weakly observed direction, docs/sysid.md; measured with
    the angle fit before the accelerometer fit, seeds 0, 1, 2: 2.06, 0.71, 0.12 %)."""
    truth = grub()
    result = identify(truth, excite_and_log(truth, 40.0, seed=0, plant="runner"))
    rows = result.table(truth)
    assert len(rows) == 9
    for row in rows:
        assert abs(row["rel_error_pct"]) < 3.0, row


def test_seed_spread_matches_numpy_statistics():
    """seed_spread: per row, mean / sample std / min / max of the refined values over the tables, and the
    worst |relative error| (None where no truth)."""
    from nmpc_arm.sysid import seed_spread

    vals = [[0.10, 5.2], [0.12, 4.9], [0.11, 5.0]]
    tables = [[{"joint": "j", "parameter": "g", "refined": v[0], "truth": 0.1, "rel_error_pct": 100 * (v[0] / 0.1 - 1)},
               {"joint": "j", "parameter": "k", "refined": v[1], "truth": None, "rel_error_pct": None}] for v in vals]
    rows = seed_spread(tables)
    arr = np.array(vals)
    for c, row in enumerate(rows):
        assert row["mean"] == pytest.approx(arr[:, c].mean()) and row["std"] == pytest.approx(arr[:, c].std(ddof=1))
        assert (row["min"], row["max"]) == (arr[:, c].min(), arr[:, c].max())
    assert rows[0]["max_abs_rel_error_pct"] == pytest.approx(20.0) and rows[1]["max_abs_rel_error_pct"] is None
    assert seed_spread(tables[:1])[0]["std"] == 0.0


@pytest.mark.slow
def test_cli_seeds_reports_spread_and_fit_quality(tmp_path):
    """--seeds 2 on the noise-free ideal plant: two identifications, each within 1 % of the truth, so every
    parameter's spread (max − min) is below 2 % of its truth; per joint the angle VAF > 99.9 % and RMS < 0.1°."""
    path = tmp_path / "sysid.json"
    rc = main(["sysid", "--params", "grub", "--seconds", "15", "--noise", "off", "--plant", "ideal", "--seeds", "2",
               "--out", str(tmp_path), "--json", str(path)])
    assert rc == 0
    doc = json.loads(path.read_text())
    seeds = doc["seeds"]
    assert seeds["seeds"] == [0, 1] and [r["seed"] for r in seeds["runs"]] == [0, 1]
    for row in seeds["spread"]:
        assert row["max_abs_rel_error_pct"] < 1.0 and row["max"] - row["min"] < 0.02 * abs(row["truth"]), row
    for run in seeds["runs"]:
        for j in run["joints"]:
            assert j["vaf_pct"] > 99.9 and j["rms_refined_deg"] < 0.1, j
    assert "Spread over seeds" in (tmp_path / "sysid_report.md").read_text()
