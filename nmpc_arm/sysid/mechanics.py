"""Joint torque gains, stiffness law and damping from logged angles and pressures.

Per joint i (pneumatics.joint_torque, the one model):
    τ_i = γ0·P0 − γ1·P1 − (k0 + k2·q_i²)·q_i − kd·q̇_i,
    M(q)·q̈ + C(q, q̇)·q̇ + g(q) = τ                               (M, C, g from params.build_model()).
τ_i is linear in θ_i = (γ0, γ1, k0, k2, kd), so its regressor columns are joint_torque evaluated at unit
parameter vectors. Rigid-body terms come from Pinocchio's RNEA along the smoothed measured trajectory
(q̇, q̈ by Savitzky–Golay differentiation), which fixes the scale of θ through the *known* inertia and
gravity. Optionally (identify_inertia) a factor c_i on the joint's own M_ii·q̈_i is estimated too; then
only gravity and the coupling terms fix the scale (weakly for the grub, whose gravity torque m·g·l·sin q
is nearly a linear-plus-cubic stiffness — see docs/sysid.md).

Two stages, as in the paper: (1) linear least squares (equation error), (2) refinement of the error
between simulated and measured angle, each joint simulated on its own with the measured pressures and
the coupling/gravity torque of the measured trajectory (refine_angle_fit: output-error least squares in
log θ after a line search of the common scale; the paper's gradient-free search of the absolute error
stalls part-way along the scale valley, docs/sysid.md "Beyond the presets").
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np
import pinocchio as pin
from scipy.optimize import least_squares, minimize_scalar
from scipy.signal import savgol_filter

from ..errors import ParameterError, ShapeError
from ..integrate import rk4_step
from ..params import ArmParams, JointParams
from ..pneumatics import joint_torque
from .data import ExperimentLog, InsufficientExcitationError

THETA_NAMES = ("gamma0_nm_per_kpa", "gamma1_nm_per_kpa", "k_stiff_nm_per_rad", "k_stiff_quad_nm_per_rad3",
               "kd_nms_per_rad")
INERTIA_NAME = "inertia_factor"
N_INPUT_ROWS = 12 # _JointSimulator's input rows
MIN_LAG = 1e-9    # smallest α·dt of the simulator's pressure shape (≈ linear interpolation)
COND_LIMIT = 1e3  # condition number of the column-normalised regressor above which we refuse to fit


@dataclass(frozen=True)
class _ThetaJoint:
    """Duck-typed stand-in for JointParams holding any numbers (or CasADi symbols) as θ, so that
    pneumatics.joint_torque evaluates the one torque law for regressors and symbolic simulation."""

    gamma0_nm_per_kpa: object
    gamma1_nm_per_kpa: object
    k_stiff_nm_per_rad: object
    k_stiff_quad_nm_per_rad3: object
    kd_nms_per_rad: object

    stiffness_nm_per_rad = JointParams.stiffness_nm_per_rad


def theta_of(joint: JointParams) -> np.ndarray:
    """θ (5,) of a joint in THETA_NAMES order."""
    return np.array([getattr(joint, n) for n in THETA_NAMES])


def torque_regressor(q: np.ndarray, v: np.ndarray, p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
    """Y (N, 5) with joint_torque(joint, q, v, p0, p1) = Y @ theta_of(joint) (arrays (N,))."""
    cols = [joint_torque(_ThetaJoint(*np.eye(5)[c]), q, v, p0, p1) for c in range(5)]
    return np.column_stack([np.broadcast_to(c, np.shape(q)) for c in cols])


@dataclass(frozen=True)
class Smoothed:
    """Savitzky–Golay smoothed angles, velocities, accelerations (N, n) [rad, rad/s, rad/s²]."""

    q: np.ndarray
    v: np.ndarray
    a: np.ndarray
    window: int


def smooth(log: ExperimentLog, window_s: float = 0.1, polyorder: int = 4) -> Smoothed:
    """q, q̇, q̈ by Savitzky–Golay filtering over window_s [s] (odd number of samples >= polyorder + 2)."""
    w = max(polyorder + 2, int(round(window_s / log.dt_s)))
    w += 1 - w % 2
    kw = dict(window_length=w, polyorder=polyorder, axis=0, delta=log.dt_s, mode="interp")
    return Smoothed(savgol_filter(log.q_rad, deriv=0, **kw), savgol_filter(log.q_rad, deriv=1, **kw),
                    savgol_filter(log.q_rad, deriv=2, **kw), w)


@dataclass(frozen=True)
class RigidBodyTerms:
    """Along a trajectory: M_ii(q) (N, n) [kg·m²] and h (N, n) [N·m] = RNEA(q, q̇, q̈) − M_ii·q̈_i,
    i.e. every rigid-body torque on joint i except its own inertial term; dh_dq (N, n) [N·m/rad] =
    ∂h_i/∂q_i (= ∂RNEA_i/∂q_i: M_ii does not depend on q_i), with which the joint simulation evaluates
    h at its own angle rather than at the measured one (fit_joints)."""

    m_diag: np.ndarray
    h: np.ndarray
    tau: np.ndarray
    dh_dq: np.ndarray


def rigid_body_terms(model: pin.Model, sm: Smoothed) -> RigidBodyTerms:
    data = model.createData()
    n_s, n = sm.q.shape
    m_diag, tau, dh_dq = np.empty((n_s, n)), np.empty((n_s, n)), np.empty((n_s, n))
    for k in range(n_s):
        tau[k] = pin.rnea(model, data, sm.q[k], sm.v[k], sm.a[k])
        m_diag[k] = np.diag(pin.crba(model, data, sm.q[k]))
        pin.computeRNEADerivatives(model, data, sm.q[k], sm.v[k], sm.a[k])
        dh_dq[k] = np.diag(data.dtau_dq)
    return RigidBodyTerms(m_diag, tau - m_diag * sm.a, tau, dh_dq)


@dataclass(frozen=True)
class JointFit:
    """Estimates of one joint: names (free parameters), theta_ls, theta_refined (len(names),),
    cond (of the normalised regressor), mae_ls_rad, mae_refined_rad (simulated vs measured angle),
    evaluations (of the refinement); fit quality of the refined simulated angle: rms_refined_rad [rad]
    and vaf_pct = 100·(1 − var(q − q_sim)/var(q)) [%] (NaN where not computed)."""

    joint: str
    names: tuple[str, ...]
    theta_ls: np.ndarray
    theta_refined: np.ndarray
    cond: float
    mae_ls_rad: float
    mae_refined_rad: float
    evaluations: int
    q_sim_ls: np.ndarray = field(repr=False)
    q_sim_refined: np.ndarray = field(repr=False)
    v_sim_ls: np.ndarray = field(repr=False)
    v_sim_refined: np.ndarray = field(repr=False)
    rms_refined_rad: float = float("nan")
    vaf_pct: float = float("nan")

    def value(self, name: str, refined: bool = True) -> float:
        return float((self.theta_refined if refined else self.theta_ls)[self.names.index(name)])


def _bladders(params: ArmParams, i: int, p_kpa: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    if not params.joints[i].actuated:
        z = np.zeros(len(p_kpa))
        return z, z
    k = params.actuated_indices.index(i)
    return p_kpa[:, 2 * k], p_kpa[:, 2 * k + 1]


def least_squares_joint(y: np.ndarray, target: np.ndarray, names: tuple[str, ...], joint: str,
                        cond_limit: float = COND_LIMIT) -> tuple[np.ndarray, float]:
    """Solve y @ theta ≈ target with normalised columns; InsufficientExcitationError when the
    condition number exceeds cond_limit (a column that the data does not excite)."""
    norms = np.linalg.norm(y, axis=0)
    if np.any(norms <= 1e-12 * max(1.0, norms.max())):
        dead = names[int(np.argmin(norms))]
        raise InsufficientExcitationError(f"joint '{joint}'", 0.0, cond_limit, f"regressor column {dead} is zero")
    yn = y / norms
    cond = float(np.linalg.cond(yn))
    if not cond < cond_limit:
        _, _, vt = np.linalg.svd(yn, full_matrices=False)
        worst = names[int(np.argmax(np.abs(vt[-1])))]
        raise InsufficientExcitationError(f"joint '{joint}'", cond, cond_limit,
                                          f"regressor condition number (weakest direction mostly {worst})")
    sol, *_ = np.linalg.lstsq(yn, target, rcond=None)
    return sol / norms, cond


class _JointSimulator:
    """One joint's forward simulation (CasADi RK4) driven by measured pressures, M_ii(t) and h(t)
    between samples; θ (6,) = (γ0, γ1, k0, k2, kd, c), inertia c·M_ii.

    M_ii and h are interpolated linearly, h corrected to the simulated angle to first order,
    h + ∂h/∂q_i·(q_i − q_i measured). Why: the grub's gravity torque taken at the measured angle carries
    that angle's 0.04° error (accelerometer smoother) into q̈: 0.042 m/s² RMS in the simulated
    tangential reading (10 Hz low-passed, true pressures), 0.0016 m/s² with the correction.
    Each pressure moves along the first-order lag of its bladder (simulate's rates_per_s α):
    P(t_k + s·dt) = P_k + (P_k+1 − P_k)·(1 − e^(−α·s·dt))/(1 − e^(−α·dt)), exact for the response of
    Ṗ = −αP + βPd to a command held over the sample (α → 0: linear interpolation; a small effect:
    docs/sysid.md "Beyond the presets"). `block` samples are advanced per mapaccum iteration (the
    per-iteration overhead dominates)."""

    def __init__(self, n_samples: int, dt_s: float, substeps: int = 2, block: int = 16) -> None:
        x = ca.SX.sym("x", 2)
        u = ca.SX.sym("u", N_INPUT_ROWS, block)  # rows: (value at k, at k+1) of p0, p1, m, h, dh/dq, q_meas
        th = ca.SX.sym("th", 6)
        lag = ca.SX.sym("lag", 2)     # α·dt of each bladder (> 0)
        joint = _ThetaJoint(th[0], th[1], th[2], th[3], th[4])
        h = dt_s / substeps
        xk, outs = x, []
        for b in range(block):
            ub = u[:, b]

            def f(xx, s, ub=ub):
                weight = [ca.expm1(-lag[j] * s) / ca.expm1(-lag[j]) for j in range(2)] + [s] * 4
                lerp = [ub[2 * j] + weight[j] * (ub[2 * j + 1] - ub[2 * j]) for j in range(6)]
                tau = joint_torque(joint, xx[0], xx[1], lerp[0], lerp[1])
                h_own = lerp[3] + lerp[4] * (xx[0] - lerp[5])
                return ca.vertcat(xx[1], (tau - h_own) / (th[5] * lerp[2]))

            for j in range(substeps):
                stages = tuple((s / substeps,) for s in (j, j + 0.5, j + 1))
                xk = rk4_step(f, xk, h, stage_args=stages)
            outs.append(xk)
        step = ca.Function("step", [x, u, th, lag], [xk, ca.horzcat(*outs)])
        self.block, self.n_steps, self.dt_s = block, n_samples - 1, float(dt_s)
        self.n_blocks = -(-self.n_steps // block)
        self.run = step.mapaccum("run", self.n_blocks, [0], [0])

    def simulate(self, x0: np.ndarray, u: np.ndarray, theta: np.ndarray,
                 rates_per_s: tuple[float, float] = (0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
        """(q (N,), v (N,)) from x0 = (q0, v0) and inputs u (N_INPUT_ROWS, N-1); rates_per_s: the bladders' α
        [1/s] for the pressures' shape within a sample (0: linear interpolation)."""
        pad = self.n_blocks * self.block - self.n_steps
        if pad:
            u = np.hstack([u, np.repeat(u[:, -1:], pad, axis=1)])
        lag = np.maximum(np.asarray(rates_per_s, dtype=float) * self.dt_s, MIN_LAG)
        _, xs = self.run(x0, u, theta, lag)
        xs = np.asarray(xs)[:, :self.n_steps]
        xs = np.hstack([np.asarray(x0, dtype=float).reshape(2, 1), xs])
        return xs[0], xs[1]


def _sim_inputs(p0, p1, m_diag, h, dh_dq=None, q_meas=None) -> np.ndarray:
    """The simulator's inputs (N_INPUT_ROWS, N-1) from signals (N,) at the samples: pressures, M_ii, h
    along the measured trajectory, ∂h/∂q_i and the measured angle there (None: 0, h taken as it is)."""
    z = np.zeros(len(p0))
    rows = []
    for sig in (p0, p1, m_diag, h, z if dh_dq is None else dh_dq, z if q_meas is None else q_meas):
        rows += [sig[:-1], sig[1:]]
    return np.vstack(rows)


def vaf_pct(measured: np.ndarray, simulated: np.ndarray) -> float:
    """Variance accounted for [%]: 100·(1 − var(measured − simulated)/var(measured))."""
    return float(100.0 * (1.0 - np.var(measured - simulated) / np.var(measured)))


@dataclass(frozen=True)
class AngleFit:
    """Result of refine_angle_fit: theta (m,), rms_rad of the simulated-angle error, evaluations."""

    theta: np.ndarray
    rms_rad: float
    evaluations: int


BAD_ANGLE_RAD = 10.0  # residual cap [rad] (a diverging simulation): far worse than any real fit
BAD_ACCEL_M_S2 = 100.0  # the same for accelerometer readings [m/s²] (≈ 10 g)


def refine_angle_fit(q_of, q_meas: np.ndarray, start: np.ndarray, max_evaluations: int = 1500, *,
                     cap: float = BAD_ANGLE_RAD) -> AngleFit:
    """Output-error refinement: the positive parameters theta (m,) minimising the RMS of
    q_of(theta) − q_meas (the simulated minus the measured angle, (N,) [rad]; or any other measured
    output, e.g. the accelerometer readings, with `cap` in its units), from `start` (m,) > 0.
    Residuals are clipped to ±cap (non-finite ones count as cap: a diverging simulation).

    Parameterised in log θ, so that the direction along which the torque law and the motion cannot tell
    the parameters apart except through the known inertia — every parameter times one factor — is one
    coordinate direction, and positivity holds. First a line search of that common factor (least squares
    on differentiated, noisy data collapses along exactly that direction: 30–75 % low on the grub), then
    Gauss–Newton/trust-region least squares (scipy.optimize.least_squares, finite-difference Jacobian),
    which follows the narrow valley to its bottom where a simplex search stalls part-way along it.
    """
    start = np.asarray(start, dtype=float)
    if not np.all(start > 0):
        raise ParameterError("start", start, "> 0 (log-parameterised refinement)", "refine_angle_fit")

    def resid(z):
        with np.errstate(invalid="ignore", over="ignore"):
            r = q_of(np.exp(z)) - q_meas
        return np.where(np.isfinite(r), np.clip(r, -cap, cap), cap)

    z0 = np.log(start)
    line = minimize_scalar(lambda c: float(np.mean(resid(z0 + c) ** 2)), bounds=(np.log(0.02), np.log(50.0)),
                           method="bounded", options={"xatol": 1e-4})
    per_iteration = 1 + len(start)  # one step and a forward-difference Jacobian
    sol = least_squares(resid, z0 + line.x, method="trf", x_scale=1.0, diff_step=1e-5, xtol=1e-10, ftol=1e-12,
                        gtol=1e-12, max_nfev=max(1, (max_evaluations - line.nfev) // per_iteration))
    return AngleFit(np.exp(sol.x), float(np.sqrt(np.mean(sol.fun**2))),
                    int(line.nfev + sol.nfev + sol.njev * len(start)))


def _refine_on_accel(log: ExperimentLog, simulate, idx: list[int], base: np.ndarray,
                     signals: tuple[np.ndarray, ...], start: np.ndarray, max_evaluations: int,
                     skip: int) -> AngleFit:
    """refine_angle_fit on the accelerometer readings of log.accel instead of the angle: the joint's
    simulated (q, q̇) = simulate(θ (6,)) and its q̈ = (τ(θ; q, q̇, P) − h)/(c·M_ii) at the samples through
    the sensor map (accel.AccelModel), simulated and measured readings both through accel.lowpass (why:
    sysid/accel.py). base: θ (6,) with the free entries idx replaced by the searched ones; signals:
    (P0, P1, M_ii, h, ∂h/∂q_i, q_i measured) (N,) at the samples, the inputs of the simulation.
    The first `skip` samples are left out: the simulation starts from the smoothed measured (q, q̇),
    and its velocity error excites the fast mode, whose r·q̈ burst (tens of m/s² for a few ms, a size
    that depends on the scale being fitted) outweighed the whole rest of a 40 s grub experiment
    (−13 % on every joint parameter with the true pressures)."""
    from .accel import lowpass

    acc = log.accel
    p0, p1, m_ii, h, dh_dq, q_meas = signals
    f_meas = lowpass(acc.f_m_s2[skip:], log.dt_s)

    def f_of(th_free):
        th = base.copy()
        th[idx] = th_free
        q, v = simulate(th)
        a = (joint_torque(_ThetaJoint(*th[:5]), q, v, p0, p1) - h - dh_dq * (q - q_meas)) / (th[5] * m_ii)
        return lowpass(acc.model.predict(q, v, a)[skip:], log.dt_s).ravel()

    return refine_angle_fit(f_of, f_meas.ravel(), start, max_evaluations, cap=BAD_ACCEL_M_S2)


def fit_joints(params: ArmParams, log: ExperimentLog, *, identify_inertia: bool = False, refine: bool = True,
               window_s: float = 0.1, cond_limit: float = COND_LIMIT, max_evaluations: int = 1500,
               fixed: dict[str, tuple[str, ...]] | None = None, pressures_kpa: np.ndarray | None = None,
               pressure_rates_per_s: np.ndarray | None = None) -> list[JointFit]:
    """Least squares, then (refine) refine_angle_fit of the simulated angle, for every joint of params;
    for the joint whose accelerometers the log carries (log.accel), of the low-passed simulated readings
    instead (_refine_on_accel; the reported MAE, RMS and VAF stay those of the angle).

    params: the arm whose geometry/inertia (build_model) is taken as known; its joint values are only
    the defaults of parameters held fixed. fixed: joint name -> parameter names held at params' values
    (default: a passive joint's gammas, which are 0, and its k2, which its small motion cannot excite).
    identify_inertia: also estimate c in c·M_ii (reported as INERTIA_NAME).
    pressures_kpa: the bladder pressures (N, 2·na) [kPa] the torque law is evaluated on (None: the log's
    measured ones; identify passes pressure.smooth_pressure's estimates).
    pressure_rates_per_s: each bladder's α (2·na,) [1/s], the shape of its pressure within a sample in
    the simulation (_JointSimulator; None: linear interpolation); identify passes the fitted ones.
    """
    log.check_matches(params)
    p_all = log.p_kpa if pressures_kpa is None else np.asarray(pressures_kpa, dtype=float)
    if p_all.shape != log.p_kpa.shape:
        raise ShapeError("pressures_kpa", p_all.shape, f"{log.p_kpa.shape} (as the log's p_kpa)")
    model = params.model()
    sm = smooth(log, window_s)
    rb = rigid_body_terms(model, sm)
    trim = slice(sm.window, log.n_samples - sm.window)
    sim = _JointSimulator(log.n_samples, log.dt_s) if refine else None
    fixed = dict(fixed or {})
    out = []
    for i, jp in enumerate(params.joints):
        hold = fixed.get(jp.name, () if jp.actuated else THETA_NAMES[:2] + (THETA_NAMES[3],))
        for name in hold:
            if name not in THETA_NAMES:
                raise ParameterError("fixed", name, f"one of {THETA_NAMES}", f"joint '{jp.name}'")
        free = [c for c, name in enumerate(THETA_NAMES) if name not in hold]
        p0, p1 = _bladders(params, i, p_all)
        rates = (0.0, 0.0) if pressure_rates_per_s is None or not jp.actuated else tuple(
            _bladders(params, i, np.asarray(pressure_rates_per_s, dtype=float)[None, :])[b][0] for b in (0, 1))
        y_full = torque_regressor(sm.q[:, i], sm.v[:, i], p0, p1)
        theta_all = np.append(theta_of(jp), 1.0)
        target = rb.tau[:, i] - y_full[:, [c for c in range(5) if c not in free]] @ theta_all[
            [c for c in range(5) if c not in free]]
        y = y_full[:, free]
        names = tuple(THETA_NAMES[c] for c in free)
        if identify_inertia:
            y = np.column_stack([y, -rb.m_diag[:, i] * sm.a[:, i]])
            target = rb.h[:, i] + (target - rb.tau[:, i])
            names += (INERTIA_NAME,)
        est, cond = least_squares_joint(y[trim], target[trim], names, jp.name, cond_limit)
        theta_ls = theta_all.copy()
        theta_ls[free + ([5] if identify_inertia else [])] = est
        if sim is None:
            nan = np.full(log.n_samples, np.nan)
            out.append(JointFit(jp.name, names, est, est.copy(), cond, np.nan, np.nan, 0, nan, nan, nan, nan))
            continue
        u = _sim_inputs(p0, p1, rb.m_diag[:, i], rb.h[:, i], rb.dh_dq[:, i], sm.q[:, i])
        x0 = np.array([sm.q[0, i], sm.v[0, i]])
        q_meas = log.q_rad[:, i]
        idx = free + ([5] if identify_inertia else [])

        def q_of(th_free, u=u, x0=x0, idx=idx, base=theta_ls, rates=rates):
            th = base.copy()
            th[idx] = th_free
            return sim.simulate(x0, u, th, rates)[0]

        floor = 1e-3 * np.abs(theta_all[idx])
        start = np.maximum(theta_ls[idx], np.where(floor > 0, floor, 1e-9))
        if log.accel is not None and log.accel.joint == i:
            ref = _refine_on_accel(log, lambda th, u=u, x0=x0, rates=rates: sim.simulate(x0, u, th, rates), idx,
                                   theta_ls, (p0, p1, rb.m_diag[:, i], rb.h[:, i], rb.dh_dq[:, i], sm.q[:, i]),
                                   start, max_evaluations, trim.start)
        else:
            ref = refine_angle_fit(q_of, q_meas, start, max_evaluations)
        theta_ref = theta_ls.copy()
        theta_ref[idx] = ref.theta
        q_ls, v_ls = sim.simulate(x0, u, theta_ls, rates)
        q_ref, v_ref = sim.simulate(x0, u, theta_ref, rates)
        err = q_ref - q_meas
        out.append(JointFit(jp.name, names, est, ref.theta, cond, float(np.mean(np.abs(q_ls - q_meas))),
                            float(np.mean(np.abs(err))), ref.evaluations, q_ls, q_ref, v_ls, v_ref,
                            float(np.sqrt(np.mean(err**2))), vaf_pct(q_meas, q_ref)))
    return out
