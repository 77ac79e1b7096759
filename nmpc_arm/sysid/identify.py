"""The identification pipeline: excitation → log → pressure and joint fits → an ArmParams."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..params import ArmParams
from .data import ExperimentLog, excitation
from .mechanics import INERTIA_NAME, JointFit, fit_joints
from .pressure import PressureFit, fit_pressures, smooth_pressure
from .simulate import NOISE_OFF, SensorNoise


def bladder_names(params: ArmParams) -> list[str]:
    """'<joint>.P0', '<joint>.P1' for each actuated joint (the interleaved column order)."""
    return [f"{j.name}.P{b}" for j in params.actuated_joints() for b in (0, 1)]


@dataclass(frozen=True)
class SysidResult:
    """identified: nominal with the refined joint values; least_squares: with the least-squares ones;
    joints: one JointFit per joint; pressures: one PressureFit per bladder (alpha, beta of a joint in
    the ArmParams = mean of its two bladders)."""

    nominal: ArmParams
    identified: ArmParams
    least_squares: ArmParams
    joints: tuple[JointFit, ...]
    pressures: tuple[PressureFit, ...]

    def table(self, truth: ArmParams | None = None) -> list[dict]:
        """One row per estimate: joint, parameter, least_squares, refined, truth, rel_error_pct."""
        rows = []
        tj = {j.name: j for j in truth.joints} if truth is not None else {}
        for fit in self.joints:
            for name in fit.names:
                t = 1.0 if name == INERTIA_NAME else (getattr(tj[fit.joint], name) if fit.joint in tj else None)
                rows.append(_row(fit.joint, name, fit.value(name, False), fit.value(name, True), t))
        by_joint = {}
        for pf in self.pressures:
            by_joint.setdefault(pf.bladder.rsplit(".", 1)[0], []).append(pf)
        for joint, fits in by_joint.items():
            for attr, ls_attr in (("alpha_per_s", "alpha_ls_per_s"), ("beta_per_s", "beta_ls_per_s")):
                t = getattr(tj[joint], attr) if joint in tj else None
                for pf in fits:
                    rows.append(_row(joint, f"{attr} ({pf.bladder.rsplit('.', 1)[1]})", getattr(pf, ls_attr),
                                     getattr(pf, attr), t))
        return rows

    def to_dict(self, truth: ArmParams | None = None) -> dict:
        """Plain dict for the results JSON: estimates table, fit quality per joint and bladder."""
        return {
            "estimates": self.table(truth),
            "joints": [{"joint": f.joint, "cond": f.cond, "mae_ls_deg": np.degrees(f.mae_ls_rad),
                        "mae_refined_deg": np.degrees(f.mae_refined_rad),
                        "rms_refined_deg": np.degrees(f.rms_refined_rad), "vaf_pct": f.vaf_pct,
                        "evaluations": f.evaluations}
                       for f in self.joints],
            "pressures": [{"bladder": p.bladder, "vaf_pct": p.vaf_pct, "rms_kpa": p.rms_kpa} for p in self.pressures],
            "max_rel_error_pct": _max_rel(self.table(truth)),
        }


def _row(joint, name, ls, ref, truth) -> dict:
    rel = None if truth in (None, 0.0) else 100.0 * (ref - truth) / abs(truth)
    rel_ls = None if truth in (None, 0.0) else 100.0 * (ls - truth) / abs(truth)
    return {"joint": joint, "parameter": name, "least_squares": float(ls), "refined": float(ref),
            "truth": None if truth is None else float(truth), "rel_error_pct": rel, "rel_error_ls_pct": rel_ls}


def _max_rel(rows) -> float | None:
    vals = [abs(r["rel_error_pct"]) for r in rows if r["rel_error_pct"] is not None]
    return max(vals) if vals else None


def seed_spread(tables: list[list[dict]]) -> list[dict]:
    """Per-parameter spread of the refined estimates over repeated identifications (one SysidResult.table
    per seed, same rows): joint, parameter, mean, std (sample, ddof 1; 0 for one seed), min, max, truth,
    and the worst relative error over the seeds [%] (None without a truth)."""
    out = []
    for rows in zip(*tables, strict=True):
        vals = np.array([r["refined"] for r in rows])
        errs = [abs(r["rel_error_pct"]) for r in rows if r["rel_error_pct"] is not None]
        out.append({"joint": rows[0]["joint"], "parameter": rows[0]["parameter"], "mean": float(vals.mean()),
                    "std": float(vals.std(ddof=1)) if len(vals) > 1 else 0.0, "min": float(vals.min()),
                    "max": float(vals.max()), "truth": rows[0]["truth"],
                    "max_abs_rel_error_pct": max(errs) if errs else None})
    return out


def _joint_params(nominal: ArmParams, fits, pressures, refined: bool) -> ArmParams:
    alpha_beta = {}
    for pf in pressures:
        joint = pf.bladder.rsplit(".", 1)[0]
        a, b = (pf.alpha_per_s, pf.beta_per_s) if refined else (pf.alpha_ls_per_s, pf.beta_ls_per_s)
        alpha_beta.setdefault(joint, []).append((a, b))
    joints = []
    for jp, fit in zip(nominal.joints, fits, strict=True):
        values = {n: max(0.0, fit.value(n, refined)) for n in fit.names if n != INERTIA_NAME}
        if jp.name in alpha_beta:
            a, b = np.mean(alpha_beta[jp.name], axis=0)
            values.update(alpha_per_s=float(a), beta_per_s=float(b))
        joints.append(replace(jp, **values))
    suffix = "identified" if refined else "least_squares"
    return nominal.with_joints(joints, name=f"{nominal.name}_{suffix}")


def identify(nominal: ArmParams, log: ExperimentLog, *, identify_inertia: bool = False, refine: bool = True,
             fixed: dict[str, tuple[str, ...]] | None = None, max_evaluations: int = 1500) -> SysidResult:
    """Fit pressure dynamics and joint parameters of `nominal`'s arm to a log (see mechanics.fit_joints
    for the options); the joint fit runs on the pressures estimated through the fitted pressure model
    (pressure.smooth_pressure), not the raw measured ones. nominal provides the known geometry and
    inertia, limits, and the values of parameters held fixed; the identified ArmParams is nominal with
    the estimated values."""
    log.check_matches(nominal)
    nominal = replace(nominal, hardware=None)  # the identified model is the controllers': no hardware table
    pressures = tuple(fit_pressures(log, bladder_names(nominal)))
    p_est = np.column_stack([smooth_pressure(pf, log.p_kpa[:, c], log.pd_kpa[:, c], log.dt_s)[0]
                             for c, pf in enumerate(pressures)])
    fits = tuple(fit_joints(nominal, log, identify_inertia=identify_inertia, refine=refine, fixed=fixed,
                            max_evaluations=max_evaluations, pressures_kpa=p_est,
                            pressure_rates_per_s=np.array([pf.alpha_per_s for pf in pressures])))
    return SysidResult(nominal, _joint_params(nominal, fits, pressures, True),
                       _joint_params(nominal, fits, pressures, False), fits, pressures)


def run_plant(params: ArmParams, pd_kpa: np.ndarray, dt_s: float, *, noise: SensorNoise = NOISE_OFF,
              seed: int = 0, config=None) -> ExperimentLog:
    """Command pd (N, 2·na) [kPa] open loop on the plant of the true params (config; None: the robot's own,
    plant.robot_plant_config: 'hardware' when params has a hardware table), one row per dt_s [s]; log q and
    p at each command time (before the command is applied), with Gaussian sensor noise."""
    from ..plant import make_plant, robot_plant_config

    plant = make_plant(params, config if config is not None else robot_plant_config(params), seed=seed)
    pd = np.asarray(pd_kpa, dtype=float)
    q, p = np.empty((len(pd), params.n_joints)), np.empty(pd.shape)
    for k in range(len(pd)):
        q[k], p[k] = plant.q, plant.p
        plant.set_command(pd[k])
        plant.advance(dt_s)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 1]))
    q = q + noise.q_std_rad * rng.standard_normal(q.shape)
    p = p + noise.p_std_kpa * rng.standard_normal(p.shape)
    return ExperimentLog(np.arange(len(pd)) * dt_s, q, p, pd)


PLANTS = ("runner", "plant", "ideal")


def excite_and_log(params: ArmParams, seconds: float, *, dt_s: float = 1.0 / 300.0, noise: SensorNoise = NOISE_OFF,
                   seed: int = 0, plant: str = "plant", sensors=None, angles: str = "raw",
                   joints: tuple[int, ...] | None = None) -> ExperimentLog:
    """The standard experiment: 'mixed' excitation on every actuated joint at once (after a per-joint
    step section for the arm), or, with `joints` (indices of actuated joints), 'mixed' excitation on
    those joints only (the others held at p_min), run on
    The plant is the robot params describes (plant.robot_plant_config: the 'hardware' profile when params
    has a hardware table, actuator.with_profile), in 'runner' and 'plant' mode:
    - 'runner': runner.run_closed_loop with a loop.ScheduleController, the simulated sensors `sensors`
      (None: sensors.default_sensor_config) and a kinematic estimator; the log is what a lab has
      (loop.experiment_from_runlog with `angles`); `noise` must stay NOISE_OFF (the sensors' own noise applies);
    - 'plant': nmpc_arm.plant driven directly, with Gaussian `noise` on q and p;
    - 'ideal': simulate.simulate_log (the model class itself), with `noise`."""
    from ..errors import ParameterError
    from .simulate import simulate_log

    if plant not in PLANTS:
        raise ParameterError("plant", plant, f"one of {PLANTS}", "excite_and_log")
    if plant == "runner" and noise != NOISE_OFF:
        raise ParameterError("noise", noise, "NOISE_OFF with plant='runner' (set the sensors' noise via sensors=)",
                             "excite_and_log")
    if joints is not None:
        pd = excitation(params, seconds, dt_s, kind="mixed", joints=tuple(joints), seed=seed)
    elif len(params.actuated_indices) > 1:
        per = seconds / 3 / len(params.actuated_indices)
        parts = [excitation(params, per, dt_s, kind="steps", joints=(i,), seed=seed + 10 + i)
                 for i in params.actuated_indices]
        parts.append(excitation(params, seconds - per * len(parts), dt_s, kind="mixed", seed=seed))
        pd = np.vstack(parts)
    else:
        pd = excitation(params, seconds, dt_s, kind="mixed", seed=seed)
    from ..pneumatics import ArmPneumatics
    from .data import slew_limit

    pn = ArmPneumatics(params)
    pd = slew_limit(pd, dt_s, pn.slew_kpa_per_s(), start_kpa=pn.pressure_limits_kpa()[0])
    if plant == "ideal":
        return simulate_log(params, pd, dt_s, noise=noise, seed=seed)
    if plant == "runner":
        from ..sensors import default_sensor_config
        from .loop import experiment_from_runlog, run_loop

        sensors = default_sensor_config(params) if sensors is None else sensors
        from ..plant import robot_plant_config

        run = run_loop(params, pd, dt_s, seed=seed, sensors=sensors, plant_config=robot_plant_config(params))
        acc = sensors.accel
        kw = {} if acc is None else {"accel_frame": acc.frame or f"link{params.n_joints}",
                                     "accel_position_m": acc.offset_m,
                                     "accel_noise_m_s2": max(acc.noise_m_s2, 1e-3)}
        return experiment_from_runlog(params, run, angles=angles, **kw)
    return run_plant(params, pd, dt_s, noise=noise, seed=seed)
