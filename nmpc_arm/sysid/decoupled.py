"""The paper's per-joint model forms and their identification, one joint at a time with the others held.

Form 'decoupled' (paper eq. 2–5; the four-state MPC's model): each actuated joint i on its own,
    I_i·q̈_i + kd·q̇_i = γ0·P0 − γ1·P1 − (k0 + k2·q_i²)·q_i,        I_i = M(q)_ii,
with no gravity term and no coupling. Gravity and whatever the other joints do to joint i during its
experiment are absorbed into its parameters, as in the paper ("gravity terms are negligible", "any actual
cross-coupling and gravity-based torques are currently being treated as disturbances"). The inertia is
not fitted: it is M(q)_ii of the known link bodies along the measured trajectory, the quantity the
decoupled MPC uses (M(q_goal)_ii, docs/architecture.md), so model and controller agree on it.

Form 'impedance' (the paper's earlier two-state MPC [10]; see control/two_state.py): the linear
impedance model with one pressure input per joint,
    I_i·q̈_i + kd·q̇_i + k0·q_i = γ·(P0 − P1)                      (k2 = 0, γ0 = γ1 = γ),
whose static inverse is its angle→pressure map ΔP(θ) = k0·θ/γ around the mean pressure.

Both are written as ArmParams with gravity_m_s2 = (0, 0, 0): the file *is* the no-gravity model, so any
controller built on it models no gravity, and the link bodies stay (they give M(q)_ii). Passive joints
keep the nominal values (the per-joint controllers do not model them).

Experiments (excite_per_joint): one per actuated joint, that joint alone excited ('mixed' excitation),
the other joints held at their rest command (p_min on both bladders). Fit (fit_joint_form), per joint on
its own experiment, the paper's two stages: least squares on M_ii(q)·q̈_i = Y·θ (q̇, q̈ by
Savitzky–Golay), then the output-error refinement of the joint simulated alone (h = 0):
mechanics.refine_angle_fit, a line search of the common scale of the parameters, then least squares.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import pinocchio as pin
from scipy.optimize import brentq

from ..errors import ParameterError
from ..params import ArmParams
from ..pneumatics import ArmPneumatics
from .data import ExperimentLog
from .mechanics import (
    COND_LIMIT,
    THETA_NAMES,
    JointFit,
    _JointSimulator,
    _sim_inputs,
    least_squares_joint,
    refine_angle_fit,
    smooth,
    torque_regressor,
    vaf_pct,
)
from .pressure import PressureFit, fit_bladder
from .simulate import NOISE_OFF, SensorNoise

MODEL_FORMS = ("coupled", "decoupled")   # `nmpc-arm sysid --model-form`; 'decoupled' also writes 'impedance'
PER_JOINT_FORMS = ("decoupled", "impedance")
IMPEDANCE_NAMES = ("gamma_nm_per_kpa", "k_stiff_nm_per_rad", "kd_nms_per_rad")
NO_GRAVITY = (0.0, 0.0, 0.0)


def without_gravity(params: ArmParams, name: str | None = None) -> ArmParams:
    """params with gravity_m_s2 = 0: the paper's model form (eq. 2), link bodies (inertia) kept."""
    return replace(params, gravity_m_s2=NO_GRAVITY, name=name or params.name)


def excite_per_joint(params: ArmParams, seconds_per_joint: float, *, dt_s: float = 1.0 / 300.0,
                     noise: SensorNoise = NOISE_OFF, seed: int = 0, plant: str = "plant", sensors=None,
                     angles: str = "raw") -> dict[int, ExperimentLog]:
    """One experiment per actuated joint of the true arm `params` (index -> log): that joint excited
    alone for seconds_per_joint [s], the others held at p_min; plant, noise, sensors, angles as in
    identify.excite_and_log (seeds seed + 100·k)."""
    from .identify import excite_and_log

    return {i: excite_and_log(params, seconds_per_joint, dt_s=dt_s, noise=noise, seed=seed + 100 * k, plant=plant,
                              sensors=sensors, angles=angles, joints=(i,))
            for k, i in enumerate(params.actuated_indices)}


def _expand(form: str, theta: np.ndarray) -> np.ndarray:
    """The simulator's θ (6,) = (γ0, γ1, k0, k2, kd, inertia factor) of a form's free parameters."""
    if form == "decoupled":
        return np.append(theta, 1.0)
    g, k0, kd = theta
    return np.array([g, g, k0, 0.0, kd, 1.0])


def held_values(form: str, joint, fixed: tuple[str, ...] = ()) -> dict[int, float]:
    """The parameters of `form` held at `joint`'s values (column index in the form's names -> value),
    for `fixed` names of THETA_NAMES (a bench measurement, e.g. gamma0_nm_per_kpa). In the impedance
    form a held γ0 or γ1 holds its single γ (at the mean of the held gains), k2 is 0 anyway."""
    for name in fixed:
        if name not in THETA_NAMES:
            raise ParameterError("fixed", name, f"one of {THETA_NAMES}", f"joint '{joint.name}'")
    if form == "decoupled":
        return {THETA_NAMES.index(n): float(getattr(joint, n)) for n in fixed}
    held = {}
    gammas = [float(getattr(joint, n)) for n in THETA_NAMES[:2] if n in fixed]
    if gammas:
        held[0] = float(np.mean(gammas))
    for col, name in ((1, "k_stiff_nm_per_rad"), (2, "kd_nms_per_rad")):
        if name in fixed:
            held[col] = float(getattr(joint, name))
    return held


def fit_joint_form(params: ArmParams, log: ExperimentLog, joint_index: int, form: str = "decoupled", *,
                   refine: bool = True, window_s: float = 0.1, cond_limit: float = COND_LIMIT,
                   max_evaluations: int = 1500, fixed: tuple[str, ...] = ()) -> JointFit:
    """Fit one actuated joint of `params` (geometry and link bodies known) in `form` ('decoupled':
    THETA_NAMES; 'impedance': IMPEDANCE_NAMES) to its own experiment log (module docstring). fixed:
    THETA_NAMES held at params' values (held_values), e.g. a bench γ0 that fixes the common scale; the
    JointFit's names and θ are the form's full set, the held ones at their values."""
    if form not in PER_JOINT_FORMS:
        raise ParameterError("form", form, f"one of {PER_JOINT_FORMS}", "fit_joint_form")
    if joint_index not in params.actuated_indices:
        raise ParameterError("joint_index", joint_index, f"an actuated joint {params.actuated_indices}",
                             "fit_joint_form")
    log.check_matches(params)
    jp = params.joints[joint_index]
    model = params.build_model()
    data = model.createData()
    sm = smooth(log, window_s)
    m_ii = np.array([pin.crba(model, data, q)[joint_index, joint_index] for q in sm.q])
    k = params.actuated_indices.index(joint_index)
    p0, p1 = log.p_kpa[:, 2 * k], log.p_kpa[:, 2 * k + 1]
    qi, vi = sm.q[:, joint_index], sm.v[:, joint_index]
    if form == "decoupled":
        y, names = torque_regressor(qi, vi, p0, p1), THETA_NAMES
    else:
        y, names = np.column_stack([p0 - p1, -qi, -vi]), IMPEDANCE_NAMES
    trim = slice(sm.window, log.n_samples - sm.window)
    held = held_values(form, jp, fixed)
    free = [c for c in range(len(names)) if c not in held]
    est = np.zeros(len(names))
    est[list(held)] = list(held.values())
    target = m_ii * sm.a[:, joint_index] - y[:, list(held)] @ est[list(held)]
    est[free], cond = least_squares_joint(y[trim][:, free], target[trim], tuple(names[c] for c in free), jp.name,
                                          cond_limit)
    q_meas = log.q_rad[:, joint_index]
    if not refine:
        nan = np.full(log.n_samples, np.nan)
        return JointFit(jp.name, names, est, est.copy(), cond, np.nan, np.nan, 0, nan, nan, nan, nan)
    sim = _JointSimulator(log.n_samples, log.dt_s)
    u = _sim_inputs(p0, p1, m_ii, np.zeros(log.n_samples))
    x0 = np.array([sm.q[0, joint_index], sm.v[0, joint_index]])

    def q_of(th_free: np.ndarray) -> np.ndarray:
        th = est.copy()
        th[free] = th_free
        return sim.simulate(x0, u, _expand(form, th))[0]

    # Start: the least-squares values (a non-positive one at 0.1 % of the largest, the refinement is in
    # log θ); refine_angle_fit first moves them along the direction only the known inertia fixes — every
    # parameter times one factor — along which noise in the differentiated angles shrinks least squares
    # (errors-in-variables: up to 30x on the arm's light wrist).
    est_free = est[free]
    start = np.where(est_free > 0.0, est_free, 1e-3 * np.abs(est_free).max())
    ref = refine_angle_fit(q_of, q_meas, start, max_evaluations)
    theta_ref = est.copy()
    theta_ref[free] = ref.theta
    q_ls, v_ls = sim.simulate(x0, u, _expand(form, np.maximum(est, 0.0)))
    q_ref, v_ref = sim.simulate(x0, u, _expand(form, theta_ref))
    err = q_ref - q_meas
    return JointFit(jp.name, names, est, theta_ref, cond, float(np.mean(np.abs(q_ls - q_meas))),
                    float(np.mean(np.abs(err))), ref.evaluations, q_ls, q_ref, v_ls, v_ref,
                    float(np.sqrt(np.mean(err**2))), vaf_pct(q_meas, q_ref))


def _joint_values(form: str, fit: JointFit, refined: bool) -> dict[str, float]:
    th = np.maximum(0.0, fit.theta_refined if refined else fit.theta_ls)
    if form == "decoupled":
        return dict(zip(THETA_NAMES, map(float, th), strict=True))
    g, k0, kd = map(float, th)
    return {"gamma0_nm_per_kpa": g, "gamma1_nm_per_kpa": g, "k_stiff_nm_per_rad": k0,
            "k_stiff_quad_nm_per_rad3": 0.0, "kd_nms_per_rad": kd}


@dataclass(frozen=True)
class PerJointSysidResult:
    """decoupled, impedance: the identified no-gravity ArmParams of each form (refined values);
    fits: form -> one JointFit per actuated joint; pressures: one PressureFit per bladder (from its
    joint's own experiment; a joint's alpha, beta = mean of its two bladders)."""

    nominal: ArmParams
    decoupled: ArmParams
    impedance: ArmParams
    fits: dict[str, tuple[JointFit, ...]]
    pressures: tuple[PressureFit, ...]

    def params(self, form: str) -> ArmParams:
        return {"decoupled": self.decoupled, "impedance": self.impedance}[form]

    def table(self) -> list[dict]:
        """One row per estimate: form, joint, parameter, least_squares, refined, nominal (the preset's
        value of the same name: NOT an error reference, the forms absorb gravity by design)."""
        by_name = {j.name: j for j in self.nominal.joints}
        rows = []
        for form, fits in self.fits.items():
            for fit in fits:
                for name, ls, ref in zip(fit.names, fit.theta_ls, fit.theta_refined, strict=True):
                    attr = "gamma0_nm_per_kpa" if name == "gamma_nm_per_kpa" else name
                    rows.append({"form": form, "joint": fit.joint, "parameter": name, "least_squares": float(ls),
                                 "refined": float(ref), "nominal": float(getattr(by_name[fit.joint], attr))})
        return rows

    def to_dict(self, truth: ArmParams | None = None) -> dict:
        """Plain dict for the results JSON: estimates, fit quality per joint (angle MAE of least squares and
        refined, RMS and VAF of the refined simulated angle) and bladder, and (with the
        true arm) each form's static rest error at ±30° and 60° goals (static_rest_error_deg)."""
        out = {"estimates": self.table(),
               "joints": [{"form": form, "joint": f.joint, "cond": f.cond, "mae_ls_deg": np.degrees(f.mae_ls_rad),
                           "mae_refined_deg": np.degrees(f.mae_refined_rad),
                           "rms_refined_deg": np.degrees(f.rms_refined_rad), "vaf_pct": f.vaf_pct,
                           "evaluations": f.evaluations}
                          for form, fits in self.fits.items() for f in fits],
               "pressures": [{"bladder": p.bladder, "vaf_pct": p.vaf_pct, "rms_kpa": p.rms_kpa}
                             for p in self.pressures]}
        if truth is not None:
            goals = np.radians([-30.0, 30.0, 60.0])
            out["static_rest_error_deg"] = {
                form: {truth.joints[i].name: [static_rest_error_deg(self.params(form), truth, i, g) for g in goals]
                       for i in truth.actuated_indices}
                for form in PER_JOINT_FORMS}
            out["static_rest_goals_deg"] = np.degrees(goals).tolist()
        return out


def identify_per_joint(nominal: ArmParams, logs: dict[int, ExperimentLog], *, refine: bool = True,
                       max_evaluations: int = 1500, fixed: dict[str, tuple[str, ...]] | None = None
                       ) -> PerJointSysidResult:
    """Both per-joint forms of every actuated joint from its own experiment (logs: joint index -> log,
    excite_per_joint), and each joint's pressure model from the same log. nominal provides geometry,
    link bodies, limits, the passive joints and the values held by `fixed` (joint name -> THETA_NAMES,
    as in mechanics.fit_joints; see fit_joint_form)."""
    nominal = replace(nominal, hardware=None)  # the identified models are the controllers': no hardware table
    missing = [i for i in nominal.actuated_indices if i not in logs]
    if missing:
        raise ParameterError("logs", sorted(logs), f"one experiment per actuated joint {nominal.actuated_indices}",
                             "identify_per_joint")
    pressures, alpha_beta = [], {}
    for k, i in enumerate(nominal.actuated_indices):
        name = nominal.joints[i].name
        pair = [fit_bladder(logs[i].p_kpa[:, 2 * k + b], logs[i].pd_kpa[:, 2 * k + b], logs[i].dt_s,
                            f"{name}.P{b}") for b in (0, 1)]
        pressures += pair
        alpha_beta[i] = (float(np.mean([p.alpha_per_s for p in pair])), float(np.mean([p.beta_per_s for p in pair])))
    fits, out = {}, {}
    for form in PER_JOINT_FORMS:
        fits[form] = tuple(fit_joint_form(nominal, logs[i], i, form, refine=refine, max_evaluations=max_evaluations,
                                          fixed=tuple((fixed or {}).get(nominal.joints[i].name, ())))
                           for i in nominal.actuated_indices)
        joints = list(nominal.joints)
        for fit, i in zip(fits[form], nominal.actuated_indices, strict=True):
            a, b = alpha_beta[i]
            joints[i] = replace(joints[i], **_joint_values(form, fit, refine), alpha_per_s=a, beta_per_s=b)
        out[form] = without_gravity(nominal.with_joints(joints), f"{nominal.name}_identified_{form}")
    return PerJointSysidResult(nominal, out["decoupled"], out["impedance"], fits, tuple(pressures))


def static_rest_error_deg(model: ArmParams, truth: ArmParams, joint_index: int, goal_rad: float,
                          p_mean_kpa: float = 50.0) -> float:
    """Where the true arm rests [deg] minus the goal [deg], joint `joint_index` alone (all other joints
    at 0), under the pressures with which `model` holds the goal at rest (its static map, mean
    p_mean_kpa, model gravity included if it has any): the steady-state error the model's own static
    map leaves, before any feedback."""
    n = truth.n_joints
    q = np.zeros(n)
    q[joint_index] = goal_rad
    mm = model.build_model()
    g_model = pin.computeGeneralizedGravity(mm, mm.createData(), q)
    p = ArmPneumatics(model).static_pressures(q, g_model, p_mean_kpa)
    tm = truth.build_model()
    td = tm.createData()
    pn = ArmPneumatics(truth)

    def residual(x: float) -> float:
        qq = np.zeros(n)
        qq[joint_index] = x
        tau = pn.torque(qq, np.zeros(n), p) - pin.computeGeneralizedGravity(tm, td, qq)
        return float(tau[joint_index])

    lo, hi = goal_rad - 0.5, goal_rad + 0.5
    return float(np.degrees(brentq(residual, lo, hi, xtol=1e-12) - goal_rad))


__all__ = ["IMPEDANCE_NAMES", "MODEL_FORMS", "PER_JOINT_FORMS", "PerJointSysidResult", "excite_per_joint",
           "fit_joint_form", "held_values", "identify_per_joint", "static_rest_error_deg", "without_gravity"]
