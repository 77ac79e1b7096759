"""The paper's decoupled four-state linear MPC: one condensed QP per actuated joint.

Per actuated joint i the model is dynamics.joint_linear_model (state [q̇, q, P0, P1], input
[Pd0, Pd1]), discretised with the bilinear transform at dt_s, plus a constant torque disturbance w_i
held over the horizon (the gravity torque −g_i(q) at the measured pose, from the arm's Pinocchio model,
when `gravity_feedforward`; the paper treated gravity as an unmodelled disturbance). Linearisation:

* inertia I_i = M(q_ref)_ii (joint-space inertia, pinocchio.crba), the stiffness secant k_s(q_ref,i);
* q_ref = the goal (actuated joints at their goal angles, passive joints at their measured angle) by
  default (`linearize_at='goal'`): at the goal the secant is exact, so the steady state has no model
  error, and the QP matrices only change when the goal does. `linearize_at='current'` uses the
  measured angles instead. A joint's QP is re-condensed only when k_s or I moved by more than
  `relin_tol` (relative) since its last linearisation.

Cost (paper eq. 8, weights control/weights.MpcWeights), per joint over k = 1..N:
    Q(q_goal − q[k])² + R q̇[k]² + S((P0[k] − P_T)² + (P1[k] − P_T)²) + du·|Pd[k] − Pd[k−1]|²
plus slack_weight·s² + slack_l1·s for one slack s ≥ 0 per joint (the largest joint-limit violation over
the horizon). Constraints (9)–(12): q_min − s ≤ q[k] ≤ q_max + s, P_min ≤ Pd[k] ≤ P_max,
|Pd[k] − Pd[k−1]| ≤ slew·dt with Pd[−1] the previous applied command. Decision variables are the
command increments ΔPd (so the slew limit is a simple bound) and s: nz = 2N + 1 per joint.
Passive joints are not controlled (as in the paper); x_pred holds them at their measured state.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from ..discretize import bilinear
from ..dynamics import joint_linear_model
from ..errors import ParameterError
from ..params import ArmParams
from ..signals import ControlStep, StateEstimate
from .base import CommandLimits, check_estimate, check_goal
from .qp import DenseQpBatch, condense
from .weights import MpcWeights

# The QP's slack variable is s·_SLACK_SCALE (s in mrad): keeps its Hessian entry near the others'.
_SLACK_SCALE = 1e3


@dataclass(frozen=True)
class LinearMpcSettings:
    """dt_s [s] controller period; horizon N [steps]; linearize_at 'goal' or 'current';
    relin_tol: relative change of k_s or I that triggers re-condensing a joint's QP;
    gravity_feedforward: add the measured-pose gravity torque as a known disturbance;
    solver / solver_options: CasADi conic plugin and its options; slack_max_rad [rad] bound on s."""

    dt_s: float = 1.0 / 300.0
    horizon: int = 20
    linearize_at: str = "goal"
    relin_tol: float = 0.02
    gravity_feedforward: bool = True
    solver: str = "daqp"
    solver_options: dict = field(default_factory=dict)
    slack_max_rad: float = 1e3

    def __post_init__(self) -> None:
        if not (np.isfinite(self.dt_s) and self.dt_s > 0):
            raise ParameterError("dt_s", self.dt_s, "> 0 s", "LinearMpcSettings")
        if not (isinstance(self.horizon, int) and self.horizon >= 1):
            raise ParameterError("horizon", self.horizon, "an integer >= 1", "LinearMpcSettings")
        if self.linearize_at not in ("goal", "current"):
            raise ParameterError("linearize_at", self.linearize_at, "'goal' or 'current'", "LinearMpcSettings")
        if not (np.isfinite(self.relin_tol) and self.relin_tol >= 0):
            raise ParameterError("relin_tol", self.relin_tol, ">= 0", "LinearMpcSettings")
        if not self.slack_max_rad > 0:
            raise ParameterError("slack_max_rad", self.slack_max_rad, "> 0 rad", "LinearMpcSettings")


class ArmModelTerms:
    """Joint-space inertia diagonal and gravity torques of an arm (Pinocchio), for decoupled models."""

    def __init__(self, params: ArmParams) -> None:
        self.model = params.build_model()
        self.data = self.model.createData()

    def inertia_diag(self, q_rad: np.ndarray) -> np.ndarray:
        """M(q)_ii [kg·m²] (n,)."""
        return np.diag(pin.crba(self.model, self.data, np.asarray(q_rad, float))).copy()

    def gravity(self, q_rad: np.ndarray) -> np.ndarray:
        """g(q) [N·m] (n,): the torque gravity demands (M q̈ + … + g(q) = τ)."""
        return pin.computeGeneralizedGravity(self.model, self.data, np.asarray(q_rad, float)).copy()


def joint_state_blocks(params: ArmParams, estimate: StateEstimate) -> np.ndarray:
    """Per actuated joint state [q̇, q, P0, P1] (na, 4) from an arm estimate."""
    idx = np.asarray(params.actuated_indices)
    p = np.asarray(estimate.p_kpa, float).reshape(-1, 2)
    return np.column_stack([np.asarray(estimate.v_rad_s, float)[idx], np.asarray(estimate.q_rad, float)[idx], p])


def full_prediction(params: ArmParams, estimate: StateEstimate, xj: np.ndarray) -> np.ndarray:
    """Arm-layout prediction (N+1, nx) from per-joint predictions xj (na, N+1, 4); passive joints held."""
    n, na = params.n_joints, params.n_actuated
    steps = xj.shape[1]
    out = np.empty((steps, 2 * n + 2 * na))
    out[:, :n] = np.asarray(estimate.q_rad, float)
    out[:, n:2 * n] = np.asarray(estimate.v_rad_s, float)
    idx = np.asarray(params.actuated_indices)
    out[:, idx] = xj[:, :, 1].T
    out[:, n + idx] = xj[:, :, 0].T
    out[:, 2 * n:] = xj[:, :, 2:].transpose(1, 0, 2).reshape(steps, 2 * na)
    return out


class DecoupledLinearMpc:
    """The four-state decoupled MPC (Controller protocol); see the module docstring."""

    name = "four-state"

    def __init__(self, params: ArmParams, weights: MpcWeights | None = None,
                 settings: LinearMpcSettings | None = None) -> None:
        self.params = params
        self.weights = weights or MpcWeights()
        self.settings = settings or LinearMpcSettings()
        self.dt_s = self.settings.dt_s
        self.limits = CommandLimits.of(params, self.dt_s)
        self._terms = ArmModelTerms(params)
        self._joints = params.actuated_joints()
        self._idx = np.asarray(params.actuated_indices)
        na, N = params.n_actuated, self.settings.horizon
        self._na, self._N = na, N
        self._nzu, self._nz, self._nc = 2 * N, 2 * N + 1, 4 * N
        self._qp = DenseQpBatch(na, self._nz, self._nc, self.settings.solver, self.settings.solver_options)
        lo, hi = self.limits.p_min_kpa.reshape(na, 2), self.limits.p_max_kpa.reshape(na, 2)
        self._p_lo, self._p_hi = np.tile(lo, (1, N)), np.tile(hi, (1, N))   # (na, 2N)
        d = self.limits.slew_per_step_kpa.reshape(na, 2)
        self._lbx = np.hstack([-np.tile(d, (1, N)), np.zeros((na, 1))])
        self._ubx = np.hstack([np.tile(d, (1, N)), np.full((na, 1), self.settings.slack_max_rad * _SLACK_SCALE)])
        self._q_lo = np.array([j.q_min_rad for j in self._joints])[:, None]
        self._q_hi = np.array([j.q_max_rad for j in self._joints])[:, None]
        # Cumulative-sum map ΔU -> U and the stacked-weight diagonal, shared by every joint.
        self._L = np.kron(np.tril(np.ones((N, N))), np.eye(2))
        self._ones = np.kron(np.ones((N, 1)), np.eye(2))
        w = self.weights
        self._Wdiag = np.tile([w.v_weight, w.q_weight, w.p_weight, w.p_weight], N)
        # Per-joint condensed data, filled by _linearize.
        self._H = np.zeros((na, self._nz, self._nz))
        self._A = np.zeros((na, self._nc, self._nz))
        self._Gx = np.zeros((na, self._nzu, 4))
        self._Gu = np.zeros((na, self._nzu, 2))
        self._Gw = np.zeros((na, self._nzu))
        self._Gg = np.zeros((na, self._nzu))
        self._G0 = np.zeros((na, self._nzu))
        self._Phi = np.zeros((na, 4 * N, 4))
        self._Gam1 = np.zeros((na, 4 * N, 2))
        self._Gamw = np.zeros((na, 4 * N))
        self._GamL = np.zeros((na, 4 * N, self._nzu))
        self._lin = np.full((na, 2), np.nan)  # (k_s, I) each joint's QP was built with
        self._last_goal: np.ndarray | None = None
        self._u_prev: np.ndarray | None = None
        self._plan: np.ndarray | None = None  # (N, 2·na) last good command plan
        self._plan_age = 0

    # ------------------------------------------------------------------ model / QP data
    def _build_joint(self, k: int, q_lin: float, inertia: float) -> None:
        joint, N, wts = self._joints[k], self._N, self.weights
        A, B = joint_linear_model(joint, inertia, q_lin_rad=q_lin)
        Bw = np.hstack([B, np.array([[1.0 / inertia], [0.0], [0.0], [0.0]])])  # + disturbance torque
        Ad, Bd = bilinear(A, Bw, self.dt_s)
        phi, gam = condense(Ad, Bd, N)
        gam = gam.reshape(4 * N, N, 3)
        gam_u = gam[:, :, :2].reshape(4 * N, 2 * N)
        gam_w = gam[:, :, 2].sum(axis=1)
        gam_l = gam_u @ self._L
        M = 2.0 * gam_l.T * self._Wdiag  # 2 ΓLᵀ W
        Hu = M @ gam_l + 2.0 * wts.du_weight * np.eye(2 * N)
        self._H[k, :2 * N, :2 * N] = 0.5 * (Hu + Hu.T)
        self._H[k, -1, -1] = (2.0 * wts.slack_weight + 1e-9) / _SLACK_SCALE**2
        gam1 = gam_u @ self._ones
        e_q = np.tile([0.0, 1.0, 0.0, 0.0], N)
        e_p = np.tile([0.0, 0.0, 1.0, 1.0], N)
        self._Gx[k], self._Gu[k], self._Gw[k] = M @ phi, M @ gam1, M @ gam_w
        self._Gg[k], self._G0[k] = -M @ e_q, -wts.p_target_kpa * (M @ e_p)
        self._Phi[k], self._Gam1[k], self._Gamw[k], self._GamL[k] = phi, gam1, gam_w, gam_l
        rows_q = gam_l[1::4]
        self._A[k, :2 * N, :2 * N] = self._L
        self._A[k, 2 * N:3 * N, :2 * N], self._A[k, 2 * N:3 * N, -1] = rows_q, 1.0 / _SLACK_SCALE
        self._A[k, 3 * N:, :2 * N], self._A[k, 3 * N:, -1] = rows_q, -1.0 / _SLACK_SCALE
        self._lin[k] = (joint.stiffness_nm_per_rad(q_lin), inertia)
        self._qp.set_matrices(k, self._H[k], self._A[k])

    def _linearize(self, q_rad: np.ndarray, goal: np.ndarray) -> list[int]:
        """Re-condense the joints whose k_s or I moved by more than relin_tol; returns their indices."""
        s = self.settings
        if s.linearize_at == "goal":
            if self._last_goal is not None and np.array_equal(goal, self._last_goal):
                return []
            q_ref = np.array(q_rad, float, copy=True)
            q_ref[self._idx] = goal
        else:
            q_ref = np.asarray(q_rad, float)
        self._last_goal = goal.copy()
        inertia = self._terms.inertia_diag(q_ref)[self._idx]
        rebuilt = []
        for k, joint in enumerate(self._joints):
            q_lin = float(q_ref[self._idx[k]])
            ks = joint.stiffness_nm_per_rad(q_lin)
            old_k, old_i = self._lin[k]
            if (np.isnan(old_k) or abs(ks - old_k) > s.relin_tol * max(old_k, 1e-12)
                    or abs(inertia[k] - old_i) > s.relin_tol * old_i):
                self._build_joint(k, q_lin, float(inertia[k]))
                rebuilt.append(k)
        return rebuilt

    # ------------------------------------------------------------------ protocol
    def reset(self, estimate: StateEstimate, u_prev_kpa: np.ndarray | None = None) -> None:
        """Forget plans and hot starts; u_prev_kpa (2·na,) [kPa] is the command in force (default: the
        measured pressures, clipped to the command limits)."""
        check_estimate(self.params, estimate)
        prev = estimate.p_kpa if u_prev_kpa is None else u_prev_kpa
        self._u_prev, _ = self.limits.enforce(np.asarray(prev, float), None)
        self._plan, self._plan_age = None, 0
        self._qp.reset()

    def step(self, t_s: float, estimate: StateEstimate, goal_rad: np.ndarray) -> ControlStep:
        """One control step: commanded pressures (2·na,) [kPa] for goal_rad (na,) [rad]."""
        t0 = time.perf_counter()
        goal = check_goal(self.params, goal_rad)
        check_estimate(self.params, estimate)
        if self._u_prev is None:
            self.reset(estimate)
        na, N = self._na, self._N
        rebuilt = self._linearize(estimate.q_rad, goal)
        x0 = joint_state_blocks(self.params, estimate)                     # (na, 4)
        uprev = self._u_prev.reshape(na, 2)
        if self.settings.gravity_feedforward:
            w = -self._terms.gravity(estimate.q_rad)[self._idx]
        else:
            w = np.zeros(na)
        g = np.empty((na, self._nz))
        g[:, :-1] = (np.einsum("jik,jk->ji", self._Gx, x0) + np.einsum("jik,jk->ji", self._Gu, uprev)
                     + self._Gw * w[:, None] + self._Gg * goal[:, None] + self._G0)
        g[:, -1] = self.weights.slack_l1 / _SLACK_SCALE
        xfree = (np.einsum("jik,jk->ji", self._Phi, x0) + np.einsum("jik,jk->ji", self._Gam1, uprev)
                 + self._Gamw * w[:, None])                                # (na, 4N) with ΔU = 0
        q_free = xfree[:, 1::4]
        up_t = np.tile(uprev, (1, N))
        big = np.full((na, N), np.inf)
        lba = np.hstack([self._p_lo - up_t, self._q_lo - q_free, -big])
        uba = np.hstack([self._p_hi - up_t, big, self._q_hi - q_free])
        res = self._qp.solve(g, lba, uba, self._lbx, self._ubx)
        du = res.z[:, :-1]
        plan = up_t + np.einsum("ik,jk->ji", self._L, np.nan_to_num(du))   # (na, 2N)
        ok = res.success
        u = plan[:, :2].copy()
        status = "ok"
        if not ok.all():
            bad = np.flatnonzero(~ok)
            src = "hold"
            if self._plan is not None and self._plan_age + 1 < N:
                u[bad] = self._plan[self._plan_age + 1].reshape(na, 2)[bad]
                src = "shifted plan"
            else:
                u[bad] = uprev[bad]
            names = [self._joints[b].name for b in bad]
            status = f"fallback: {src} for {names} (QP: {[res.status[b] for b in bad]})"
        if ok.all():
            self._plan = plan.reshape(na, N, 2).transpose(1, 0, 2).reshape(N, 2 * na)
            self._plan_age = 0
        else:
            self._plan_age += 1
        u_cmd, clipped = self.limits.enforce(u.reshape(-1), self._u_prev)
        self._u_prev = u_cmd
        xj = np.empty((na, N + 1, 4))
        xj[:, 0] = x0
        xj[:, 1:] = (xfree + np.einsum("jik,jk->ji", self._GamL, np.nan_to_num(du))).reshape(na, N, 4)
        x_pred = full_prediction(self.params, estimate, xj)
        if clipped and status == "ok":
            status = "ok (clipped to limits)"
        return ControlStep(
            u_kpa=u_cmd, x_pred=x_pred, status=status, solve_time_s=time.perf_counter() - t0,
            iterations=int(res.iterations.sum()), fallback_used=not ok.all(),
            info={"qp_time_s": res.solve_time_s, "relinearized": rebuilt,
                  "slack_rad": res.z[:, -1] / _SLACK_SCALE, "qp_status": res.status},
        )
