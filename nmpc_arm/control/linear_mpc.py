"""The paper's decoupled four-state linear MPC: one condensed QP per actuated joint.

Per actuated joint i the model is dynamics.joint_linear_model (state [q̇, q, P0, P1], input
[Pd0, Pd1]), discretised with the bilinear transform at dt_s, plus a constant torque disturbance w_i
held over the horizon (the gravity torque −g_i(q) at the measured pose, from the arm's Pinocchio model,
when `gravity_feedforward`; the paper treated gravity as an unmodelled disturbance), plus the joint's
entry of any known external torque given by set_disturbance (e.g. control/disturbance.py). Linearisation:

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

import numpy as np

from ..discretize import bilinear
from ..dynamics import joint_linear_model
from ..params import ArmParams
from ..signals import ControlStep, StateEstimate
from .decoupled import (  # noqa: F401  (ArmModelTerms, full_prediction, joint_state_blocks: re-exported)
    ArmModelTerms,
    DecoupledMpcBase,
    full_prediction,
    joint_state_blocks,
)
from .qp import condense
from .settings import MpcSettings
from .weights import MpcWeights

_NF = 9   # step features per joint: [q̇, q, P0, P1, Pd0_prev, Pd1_prev, w, q_goal, 1]


class DecoupledLinearMpc(DecoupledMpcBase):
    """The four-state decoupled MPC (Controller protocol, AcceptsDisturbance); see the module docstring.

    settings: control.settings.LinearMpcSettings, or the common MpcSettings (dt_s, horizon; defaults for
    the rest).
    """

    name = "four-state"

    def __init__(self, params: ArmParams, weights: MpcWeights | None = None,
                 settings: MpcSettings | None = None) -> None:
        super().__init__(params, weights, settings, inputs_per_step=2)
        na, N = self._na, self._N
        lo, hi = self.limits.p_min_kpa.reshape(na, 2), self.limits.p_max_kpa.reshape(na, 2)
        self._p_lo, self._p_hi = np.tile(lo, (1, N)), np.tile(hi, (1, N))   # (na, 2N)
        d = self.limits.slew_per_step_kpa.reshape(na, 2)
        self._lbx, self._ubx = self._increment_box(np.tile(d, (1, N)))
        # Stacked-input map and the stacked-weight diagonal, shared by every joint.
        self._ones = np.kron(np.ones((N, 1)), np.eye(2))
        w = self.weights
        self._Wdiag = np.tile([w.v_weight, w.q_weight, w.p_weight, w.p_weight], N)
        # Per-joint condensed data, filled by _build_joint: one affine map per joint from the step's features
        # f = [q̇, q, P0, P1, Pd0_prev, Pd1_prev, w, q_goal, 1] (_NF) to [QP gradient (nu); free response
        # (4N)] (the rest of the step is a few in-place vector operations: no per-joint Python).
        self._F = np.zeros((na, self._nzu + 4 * N, _NF))
        self._GamL = np.zeros((na, 4 * N, self._nzu))
        # Step buffers, written in place each step (constant parts set here).
        self._feat = np.zeros((na, _NF, 1))
        self._feat[:, -1] = 1.0
        self._g = self._gradient(np.zeros((na, self._nzu)))
        self._lba, self._uba = self._bounds(np.zeros((na, self._nzu)), np.zeros((na, self._nzu)), np.zeros((na, N)))
        self._q_rows = slice(self._nzu, self._nzu + N), slice(self._nzu + N, self._nzu + 2 * N)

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
        gam1 = gam_u @ self._ones
        e_q = np.tile([0.0, 1.0, 0.0, 0.0], N)
        e_p = np.tile([0.0, 0.0, 1.0, 1.0], N)
        nu = self._nzu
        F = self._F[k]
        F[:nu, :4], F[:nu, 4:6], F[:nu, 6] = M @ phi, M @ gam1, M @ gam_w
        F[:nu, 7], F[:nu, 8] = -M @ e_q, -wts.p_target_kpa * (M @ e_p)
        F[nu:, :4], F[nu:, 4:6], F[nu:, 6] = phi, gam1, gam_w   # free response: no goal, no constant
        self._GamL[k] = gam_l
        self._set_joint_qp(k, M @ gam_l + 2.0 * wts.du_weight * np.eye(2 * N), gam_l[1::4])

    # ------------------------------------------------------------------ protocol
    def step(self, t_s: float, estimate: StateEstimate, goal_rad: np.ndarray) -> ControlStep:
        """One control step: commanded pressures (2·na,) [kPa] for goal_rad (na,) [rad]."""
        t0, goal, rebuilt = self._begin_step(estimate, goal_rad)
        na, N, nu, idx = self._na, self._N, self._nzu, self._idx
        uprev = self._u_prev.reshape(na, 2)
        f = self._feat[:, :, 0]
        f[:, 0], f[:, 1] = np.asarray(estimate.v_rad_s, float)[idx], np.asarray(estimate.q_rad, float)[idx]
        f[:, 2:4], f[:, 4:6] = np.asarray(estimate.p_kpa, float).reshape(na, 2), uprev
        if self.settings.gravity_feedforward:
            f[:, 6] = self._disturbance[idx] - self._terms.gravity(estimate.q_rad)[idx]
        else:
            f[:, 6] = self._disturbance[idx]                                  # set_disturbance (0 by default)
        f[:, 7] = goal
        out = np.matmul(self._F, self._feat)[:, :, 0]                         # (na, nu + 4N)
        xfree = out[:, nu:]                                                    # (na, 4N) with ΔU = 0
        g, lba, uba = self._g, self._lba, self._uba
        g[:, :-1] = out[:, :nu]
        up_t = np.tile(uprev, (1, N))
        np.subtract(self._p_lo, up_t, out=lba[:, :nu])
        np.subtract(self._p_hi, up_t, out=uba[:, :nu])
        q_free = xfree[:, 1::4]
        lo_rows, hi_rows = self._q_rows
        np.subtract(self._q_lo, q_free, out=lba[:, lo_rows])
        np.subtract(self._q_hi, q_free, out=uba[:, hi_rows])
        res = self._solve_qp(g, lba, uba, self._lbx, self._ubx)
        du = res.z[:, :-1] if res.success.all() else np.nan_to_num(res.z[:, :-1])
        plan = up_t + du @ self._L.T                                            # (na, 2N)
        u, status = self._choose_plan(res, plan.reshape(na, N, 2), uprev)
        u_cmd, clipped = self.limits.enforce(u.reshape(-1), self._u_prev)
        self._u_prev = u_cmd
        xj = np.empty((na, N + 1, 4))
        xj[:, 0] = f[:, :4]
        xj[:, 1:] = (xfree + np.matmul(self._GamL, du[:, :, None])[:, :, 0]).reshape(na, N, 4)
        return self._result(t0, u_cmd, clipped, full_prediction(self.params, estimate, xj), status, res, rebuilt)
