"""Coupled whole-arm NMPC: all joints at once with the rigid-body + pneumatic model, solved by Ipopt.

Transcription (class ``Transcription``, reusable by other solvers, e.g. a real-time-iteration SQP):
multiple shooting with the inverse-dynamics form. Per node k = 0..N the decision variables are

    x_k = [q, v, p] (nx),  up_k = command in force before u_k (nu),  a_k = q̈ (n),
    s_k (n, k >= 1) joint-limit slacks,  u_k (nu, k < N) commanded pressures,

ordered node by node. Constraints:

    res_k   rnea(q_k, v_k, a_k) − tau_pneu(q_k, v_k, p_k) − tau_ext = 0       (the only nonlinear ones)
    dyn_k   trapezoidal (Newmark average acceleration) for q, v; exact zero-order hold for p:
            q⁺ = q + h/2·(v + v⁺),  v⁺ = v + h/2·(a + a⁺),  p⁺ = e^{−αh}·p + (β/α)(1 − e^{−αh})·u,
            up⁺ = u  (the previous input carried in the state keeps the stage structure)
    slew_k  |u_k − up_k| ≤ slew·dt (k = 0, the control period) or slew·h (k >= 1)
    lim_k   q_min − s_k ≤ q_k ≤ q_max + s_k,  s_k >= 0
    box     p_min ≤ u_k ≤ p_max

tau_ext (n,) [N·m] is a known external joint torque held over the horizon, an NLP parameter after the
goal (zero unless set_disturbance gives one, e.g. a disturbance observer's estimate, control/disturbance.py);
tau_pneu's bladder gains and stiffness are the NLP parameter theta after it (pneumatics.ArmPneumatics.
torque_parameters; the model's own unless set_model_parameters gives others, control/adaptation.py).
The trapezoidal rule is A-stable: the stiff wrist/humeral modes (|λ| up to ≈ 735 1/s for the King
Louie arm, |λ|·h ≈ 2.4 at h = 1/300 s, at the edge of RK4's real-axis bound 2.79) stay stable for any
prediction step h. The cost is the decoupled MPC's (control/weights.py, paper eq. 8) summed over
k = 1..N: Q·(q_goal − q)² on actuated joints, R·q̇² on all joints, S·(P − P_T)², du·(u − up)²,
slack_weight·s² + slack_l1·s. Every cost term is linear least squares in the variables, so the
Gauss–Newton Hessian is the cost's constant Hessian (Ipopt: ``hess_lag`` + ``hessian_constant``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..dynamics import ArmDynamics
from ..errors import ParameterError, check_vector
from ..params import ArmParams
from ..signals import ControlStep, StateEstimate
from .base import CommandLimits, check_estimate, check_goal, check_mpc_settings, check_reset
from .grid import StageGrid
from .interrupt import interrupt_guard
from .settings import MpcSettings, NmpcSettings
from .terminal import LqrTerminalCost
from .weights import MpcWeights

_SUCCESS = ("Solve_Succeeded", "Solved_To_Acceptable_Level")

# Ipopt settings tuned on King Louie's arm (N = 20, 1/300 s): the warm-started solve uses a small
# initial barrier parameter and no NLP scaling (median 5 iterations); a cold start (first step, after
# reset or a failure) uses Ipopt's adaptive barrier from its default mu_init.
DEFAULT_IPOPT = {
    "print_level": 0,
    "sb": "yes",
    "tol": 1e-4,
    "acceptable_tol": 1e-3,
    "max_iter": 100,
    "hessian_constant": "yes",
    "nlp_scaling_method": "none",
    "mumps_pivot_order": 0,
    "mumps_scaling": 0,
    "mumps_permuting_scaling": 0,
}
WARM_IPOPT = {
    "mu_strategy": "monotone",
    "mu_init": 1e-5,
    "warm_start_init_point": "yes",
    "warm_start_bound_push": 1e-6,
    "warm_start_mult_bound_push": 1e-6,
    "warm_start_slack_bound_push": 1e-6,
}
COLD_IPOPT = {"mu_strategy": "adaptive"}


@dataclass(frozen=True)
class _Blocks:
    """Offsets of named blocks (name, k) in a stacked vector."""

    index: dict
    size: int

    def __getitem__(self, key) -> np.ndarray:
        return self.index[key]

    def shift_map(self, steps: int) -> np.ndarray:
        """For each entry, the index of the same quantity `steps` nodes later (the last one repeated)."""
        out = np.arange(self.size)
        ks = {}
        for (name, k) in self.index:
            ks.setdefault(name, []).append(k)
        for (name, k), idx in self.index.items():
            src = min(k + steps, max(ks[name]))
            out[idx] = self.index[(name, src)]
        return out


def _blocks(spec) -> _Blocks:
    index, off = {}, 0
    for key, size in spec:
        index[key] = np.arange(off, off + size)
        off += size
    return _Blocks(index, off)


class Transcription:
    """The NLP of the coupled NMPC (see module docstring), as CasADi SX expressions and bounds.

    dyn: the whole-arm model; horizon N; step_s h [s] (prediction step); dt_s [s] control period
    (first slew limit); weights: the shared cost weights; grid: the stage lengths (control/grid.py; None:
    N stages of step_s; given, step_s is its first stage); terminal: add the terminal cost
    (z_N − z_ref)ᵀ P (z_N − z_ref) on z_N = [x_N; up_N] with P and z_ref NLP parameters (control/terminal.py).
    Attributes: w (nw,), g (ng,), f (scalar), goal (na), tau_ext (n), theta (torque-law parameters) and
    p_nlp = [goal; tau_ext; theta] (the NLP's parameter vector; with terminal, then vec(P) (column-major)
    and z_ref) SX; theta0: the model's own theta; hessian (constant cost Hessian of the stage costs, nw×nw
    DM); w_blocks, g_blocks (index maps); residual: the per-node nonlinear Function (x, a) -> (n,) without
    tau_ext (g holds residual_with(x, a, theta) − tau_ext, the same residual with the torque-law parameters
    an input); defect: the per-stage linear Function (x_k, up_k, a_k, u_k, x_k1, up_k1, a_k1) -> (nx + nu,)
    of the first stage, stage_defect(k) that of stage k; stage_zoh: per stage the pressures' (decay, gain).
    """

    def __init__(self, dyn: ArmDynamics, horizon: int, step_s: float, dt_s: float, weights: MpcWeights,
                 grid: StageGrid | None = None, terminal: bool = False) -> None:
        if grid is None:
            grid = StageGrid.uniform_of(step_s, horizon)
        if grid.N != int(horizon):   # internal invariant: the settings check it
            raise AssertionError("the grid's stage count differs from the horizon")
        self.grid, self.terminal = grid, bool(terminal)
        self.dyn, self.N, self.h, self.dt_s, self.weights = dyn, int(horizon), grid.h_s[0], float(dt_s), weights
        n, na, nx, nu, N, h = dyn.n, dyn.na, dyn.nx, dyn.nu, self.N, self.h
        pn, params = dyn.pneumatics, dyn.params
        x, a = ca.SX.sym("x", nx), ca.SX.sym("a", n)
        self.residual = ca.Function("residual", [x, a], [dyn.f_implicit(x, a, ca.DM.zeros(nu))], ["x", "a"], ["res"])
        self.residual_with = dyn.f_implicit_with()
        self.theta0 = pn.torque_parameters()

        self.p_decay, self.p_gain = pn.pressure_zoh(h)  # exact zero-order hold of the pressures
        self.stage_zoh = [pn.pressure_zoh(hk) for hk in grid.h_s]
        self._defects = {hk: self._defect_function(hk) for hk, _ in grid.runs()}
        self.defect = self._defects[h]

        spec = []
        for k in range(N + 1):
            spec += [(("x", k), nx), (("up", k), nu), (("a", k), n)]
            if k >= 1:
                spec.append((("s", k), n))
            if k < N:
                spec.append((("u", k), nu))
        self.w_blocks = wb = _blocks(spec)
        gspec = []
        for k in range(N + 1):
            gspec.append((("res", k), n))
            if k >= 1:
                gspec += [(("lo", k), n), (("hi", k), n)]
            if k < N:
                gspec += [(("dyn", k), nx + nu), (("slew", k), nu)]
        self.g_blocks = gb = _blocks(gspec)

        self.w = w = ca.SX.sym("w", wb.size)
        self.goal = goal = ca.SX.sym("goal", na)
        self.tau_ext = tau_ext = ca.SX.sym("tau_ext", n)
        self.theta = theta = ca.SX.sym("theta", self.theta0.size)
        self.p_nlp = ca.vertcat(goal, tau_ext, theta)

        def var(name, k):
            return w[wb[(name, k)].tolist()]

        node_c = None if grid.uniform else grid.node_weights   # cost weight of node k: h_{k-1} / h_0

        order = list(gb.index)
        parts = {}
        wt = weights
        act = list(params.actuated_indices)
        f = 0
        for k in range(N + 1):
            xk, ak = var("x", k), var("a", k)
            parts[("res", k)] = self.residual_with(xk, ak, theta) - tau_ext
            if k >= 1:
                qk, vk, pk = pn.split(xk)
                sk = var("s", k)
                parts[("lo", k)] = qk + sk
                parts[("hi", k)] = qk - sk
                track = wt.q_weight * ca.sumsqr(goal - qk[act]) + wt.v_weight * ca.sumsqr(vk)
                f += track if node_c is None else float(node_c[k - 1]) * track
                press = wt.p_weight * ca.sumsqr(pk - wt.p_target_kpa)
                f += press if node_c is None else float(node_c[k - 1]) * press
                f += wt.slack_weight * ca.sumsqr(sk) + wt.slack_l1 * ca.sum1(sk)
            if k < N:
                uk, upk = var("u", k), var("up", k)
                parts[("dyn", k)] = self.stage_defect(k)(xk, upk, ak, uk, var("x", k + 1), var("up", k + 1),
                                                         var("a", k + 1))
                parts[("slew", k)] = uk - upk
                f += wt.du_weight * ca.sumsqr(uk - upk)
        self._g_parts = parts
        self.g = ca.vertcat(*[parts[key] for key in order])
        H = ca.hessian(f, w)[0]
        if ca.depends_on(H, ca.vertcat(w, goal)):
            raise AssertionError("the NMPC cost must be linear least squares")  # internal invariant
        self.hessian = ca.DM(ca.evalf(H))
        # terminal cost: z_N = [x_N; up_N] (up_N = u_{N-1}), its weight P and reference z_ref parameters
        self.terminal_index = np.concatenate([wb[("x", N)], wb[("up", N)]])
        if self.terminal:
            nt = nx + nu
            self.terminal_P, self.terminal_ref = ca.SX.sym("P_term", nt, nt), ca.SX.sym("z_ref", nt)
            dz = w[self.terminal_index.tolist()] - self.terminal_ref
            f += ca.dot(dz, ca.mtimes(self.terminal_P, dz))
            self.p_nlp = ca.vertcat(self.p_nlp, ca.vec(self.terminal_P), self.terminal_ref)
        self.f = f

        lo_p, hi_p = pn.pressure_limits_kpa()
        self.p_min_kpa, self.p_max_kpa = lo_p, hi_p
        self.slew_kpa_per_s = pn.slew_kpa_per_s()
        self.q_min_rad, self.q_max_rad = params.q_limits_rad
        self._bounds_template: tuple[np.ndarray, ...] | None = None

    def _defect_function(self, h: float) -> ca.Function:
        """The linear defect of a stage of length h [s] (see the module docstring)."""
        dyn, pn = self.dyn, self.dyn.pneumatics
        nx, nu, n = dyn.nx, dyn.nu, dyn.n
        decay, gain = pn.pressure_zoh(h)
        x, a, u = ca.SX.sym("x", nx), ca.SX.sym("a", n), ca.SX.sym("u", nu)
        up, x1, up1, a1 = ca.SX.sym("up", nu), ca.SX.sym("x1", nx), ca.SX.sym("up1", nu), ca.SX.sym("a1", n)
        q, v, p = pn.split(x)
        q1, v1, p1 = pn.split(x1)
        defect = ca.vertcat(
            q1 - q - 0.5 * h * (v + v1),
            v1 - v - 0.5 * h * (a + a1),
            p1 - ca.DM(decay) * p - ca.DM(gain) * u,
            up1 - u,
        )
        return ca.Function("defect", [x, up, a, u, x1, up1, a1], [defect])

    def stage_defect(self, k: int) -> ca.Function:
        """The defect Function of stage k (0..N−1): that of its length h_k."""
        return self._defects[self.grid.h_s[k]]

    # ------------------------------------------------------------------ bounds and guesses
    def bounds(self, x0: np.ndarray, u_prev: np.ndarray) -> tuple[np.ndarray, ...]:
        """(lbw, ubw, lbg, ubg) for initial state x0 (nx,) and command in force u_prev (nu,)."""
        if self._bounds_template is None:
            self._bounds_template = self._static_bounds()
        lbw, ubw, lbg, ubg = (b.copy() for b in self._bounds_template)
        wb = self.w_blocks
        lbw[wb[("x", 0)]] = ubw[wb[("x", 0)]] = x0
        lbw[wb[("up", 0)]] = ubw[wb[("up", 0)]] = u_prev
        return lbw, ubw, lbg, ubg

    def _static_bounds(self) -> tuple[np.ndarray, ...]:
        wb, gb, N = self.w_blocks, self.g_blocks, self.N
        lbw, ubw = np.full(wb.size, -np.inf), np.full(wb.size, np.inf)
        lbg, ubg = np.zeros(gb.size), np.zeros(gb.size)
        for k in range(N + 1):
            if k >= 1:
                lbw[wb[("s", k)]] = 0.0
                lbg[gb[("lo", k)]], ubg[gb[("lo", k)]] = self.q_min_rad, np.inf
                lbg[gb[("hi", k)]], ubg[gb[("hi", k)]] = -np.inf, self.q_max_rad
            if k < N:
                lbw[wb[("u", k)]], ubw[wb[("u", k)]] = self.p_min_kpa, self.p_max_kpa
                ds = self.slew_kpa_per_s * (self.dt_s if k == 0 else self.grid.h_s[k - 1])
                lbg[gb[("slew", k)]], ubg[gb[("slew", k)]] = -ds, ds
        return lbw, ubw, lbg, ubg

    def constant_guess(self, x0: np.ndarray, u_prev: np.ndarray) -> np.ndarray:
        """w holding x0 and u_prev over the horizon (accelerations and slacks zero)."""
        wb, w = self.w_blocks, np.zeros(self.w_blocks.size)
        for k in range(self.N + 1):
            w[wb[("x", k)]] = x0
            w[wb[("up", k)]] = u_prev
            if k < self.N:
                w[wb[("u", k)]] = u_prev
        return w

    def unpack(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(x_pred (N+1, nx), u_plan (N, nu)) from a solution w."""
        w = np.asarray(w, dtype=float).reshape(-1)
        xs = np.stack([w[self.w_blocks[("x", k)]] for k in range(self.N + 1)])
        us = np.stack([w[self.w_blocks[("u", k)]] for k in range(self.N)])
        return xs, us

    def stage_jacobian(self) -> ca.Function:
        """The per-node Function (x, a, theta) -> (res (n,), jac_nz): the residual with the torque-law
        parameters theta and the nonzeros of its Jacobian with respect to [x; a] (in column-major order of
        ``stage_jacobian_sparsity``)."""
        x, a = ca.SX.sym("x", self.dyn.nx), ca.SX.sym("a", self.dyn.n)
        th = ca.SX.sym("theta", self.theta0.size)
        res = self.residual_with(x, a, th)
        J = ca.jacobian(res, ca.vertcat(x, a))
        return ca.Function("nmpc_stage_jac", [x, a, th], [res, ca.vertcat(*J.nonzeros())], ["x", "a", "theta"],
                           ["res", "jac_nz"])

    def jac_g(self, stage: ca.Function | None = None) -> ca.Function:
        """Ipopt's jac_g (w, p_nlp) -> (g, ∂g/∂w) assembled from the per-node stage Jacobian (called once
        per node through map; pass a compiled copy of ``stage_jacobian()`` for speed) and the constant
        Jacobian of the linear constraints."""
        stage = stage if stage is not None else self.stage_jacobian()
        wb, gb, N, n, nx = self.w_blocks, self.g_blocks, self.N, self.dyn.n, self.dyn.nx
        w_sym = self.w
        # the linear rows are homogeneous in w: g_lin = J_lin·w
        g_lin = ca.vertcat(*[ca.SX.zeros(n) if key[0] == "res" else self._g_parts[key] for key in gb.index])
        J_lin = ca.DM(ca.evalf(ca.jacobian(g_lin, w_sym)))
        x, a, th = ca.SX.sym("x", nx), ca.SX.sym("a", n), ca.SX.sym("theta", self.theta0.size)
        st_sp = ca.jacobian(self.residual_with(x, a, th), ca.vertcat(x, a)).sparsity()
        st_rows, st_cols = (np.asarray(v) for v in st_sp.get_triplet())
        rows, cols, vals = [list(v) for v in J_lin.sparsity().get_triplet()] + [list(J_lin.nonzeros())]
        res_rows, res_cols = [], []
        for k in range(N + 1):
            rk = gb[("res", k)]
            ck = np.concatenate([wb[("x", k)], wb[("a", k)]])
            res_rows += rk[st_rows].tolist()
            res_cols += ck[st_cols].tolist()
        n_lin = len(rows)
        sp_all = ca.Sparsity.triplet(gb.size, wb.size, rows + res_rows, cols + res_cols)
        trip = dict(zip(zip(*sp_all.get_triplet(), strict=True), range(sp_all.nnz()), strict=True))
        base = np.zeros(sp_all.nnz())
        base[[trip[rc] for rc in zip(rows, cols, strict=True)]] = vals
        res_nz = [trip[rc] for rc in zip(res_rows, res_cols, strict=True)]
        if n_lin + len(res_nz) != sp_all.nnz():
            raise AssertionError("overlapping Jacobian blocks")  # internal invariant
        w = ca.MX.sym("w", wb.size)
        pm = ca.MX.sym("p", self.p_nlp.numel())
        na, nth = self.goal.numel(), self.theta0.size
        tau_ext, theta = pm[na:na + n], pm[na + n:na + n + nth]
        cols_xa = np.concatenate([np.concatenate([wb[("x", k)], wb[("a", k)]]) for k in range(N + 1)])
        XA = ca.reshape(w[cols_xa.tolist()], nx + n, N + 1)
        res, jnz = stage.map(N + 1)(XA[:nx, :], XA[nx:, :], ca.repmat(theta, 1, N + 1))
        res_g = np.concatenate([gb[("res", k)] for k in range(N + 1)])
        P = ca.DM.triplet(res_g.tolist(), list(range(len(res_g))), [1.0] * len(res_g), gb.size, len(res_g))
        g = ca.mtimes(ca.DM(J_lin), w) + ca.mtimes(P, ca.vec(res - ca.repmat(tau_ext, 1, N + 1)))
        J = ca.MX(ca.DM(sp_all, base))
        J.nz[res_nz] = ca.vec(jnz)
        return ca.Function("nlp_jac_g", [w, pm], [g, J], ["x", "p"], ["g", "jac_g_x"])

    def hess_lag(self) -> ca.Function:
        """Ipopt's hess_lag: (x, p, lam_f, lam_g) -> upper triangle of lam_f · H (Gauss–Newton; with the
        terminal cost, H + 2P on the z_N block, P read from p)."""
        w, goal = ca.SX.sym("w", self.w_blocks.size), ca.SX.sym("p", self.p_nlp.numel())
        lam_f, lam_g = ca.SX.sym("lam_f"), ca.SX.sym("lam_g", self.g_blocks.size)
        H = ca.SX(self.hessian)
        if self.terminal:
            nt, off = self.terminal_index.size, self.goal.numel() + self.tau_ext.numel() + self.theta0.size
            P = ca.reshape(goal[off:off + nt * nt], nt, nt)
            idx = self.terminal_index.tolist()
            H[idx, idx] = H[idx, idx] + P + P.T
        H = ca.triu(H)
        return ca.Function("nlp_hess_l", [w, goal, lam_f, lam_g], [lam_f * H],
                           ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"])


class CoupledNmpc:
    """Whole-arm NMPC (Controller protocol, AcceptsDisturbance) on the coupled model, solved by Ipopt
    each step.

    params: the arm; weights: the shared MPC cost (default MpcWeights()); settings: NmpcSettings (control
    period dt_s, horizon N, prediction step step_s or a graded grid stage_dt_s (control/grid.py; the warm
    start is then not shifted), terminal_cost (control/terminal.py), known payload_kg at 'ee', solver and
    solver_options, max_solve_time_s, codegen of the per-node stage Jacobian to C under cache_dir), or the
    common MpcSettings. goal_rad (na,) for the actuated joints.
    """

    name = "nmpc"

    def __init__(self, params: ArmParams, weights: MpcWeights | None = None,
                 settings: MpcSettings | None = None) -> None:
        self.settings = st = NmpcSettings.coerce(settings)
        self.dt_s = float(st.dt_s)
        self.horizon = st.horizon
        self.step_s = st.prediction_step_s
        self.weights = weights if weights is not None else MpcWeights()
        if not isinstance(self.weights, MpcWeights):
            raise ParameterError("weights", weights, "an MpcWeights", "CoupledNmpc")
        check_mpc_settings(params, self.weights, self.dt_s, st.horizon)
        self.max_solve_time_s = None if st.max_solve_time_s is None else float(st.max_solve_time_s)
        self.params = params
        self.dynamics = ArmDynamics(params, payload_kg=st.payload_kg)
        self.limits = CommandLimits.of(params, self.dt_s)
        self.grid = st.grid
        self.tr = Transcription(self.dynamics, st.horizon, self.step_s, self.dt_s, self.weights, grid=self.grid,
                                terminal=st.terminal_cost)
        self._terminal = LqrTerminalCost(self.tr) if st.terminal_cost else None
        self.solver_name = st.solver
        self.codegen_info = self._stage_function(st.codegen, st.cache_dir)
        self._solver_cold = self._build_solver(st.solver_options, COLD_IPOPT, "cold")
        self._solver_warm = self._build_solver(st.solver_options, WARM_IPOPT, "warm")
        self._shift_w = self.tr.w_blocks.shift_map(max(1, round(self.dt_s / self.step_s)))
        self._shift_g = self.tr.g_blocks.shift_map(max(1, round(self.dt_s / self.step_s)))
        if self.step_s > 1.5 * self.dt_s or not self.grid.uniform:  # nodes of several periods: no shift
            self._shift_w, self._shift_g = np.arange(self.tr.w_blocks.size), np.arange(self.tr.g_blocks.size)
        self._u_prev: np.ndarray | None = None
        self._warm: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._plan: tuple[np.ndarray, np.ndarray] | None = None  # (x_pred, u_plan) of the last solve
        self._plan_age = 0
        self._tau_ext = np.zeros(params.n_joints)  # known external joint torques (set_disturbance)
        self._theta = self.tr.theta0.copy()        # torque-law parameters (set_model_parameters)

    def set_disturbance(self, tau_nm: np.ndarray) -> None:
        """Known external joint torques tau_nm (n,) [N·m] (e.g. a disturbance observer's estimate) in the
        model from the next step on (the NLP parameter tau_ext; zero by default, kept across reset)."""
        tau = check_vector("tau_nm", tau_nm, self.params.n_joints)
        self._tau_ext = tau

    @property
    def model_parameters(self) -> np.ndarray:
        """The torque-law parameters θ in the model (pneumatics.ArmPneumatics.torque_parameters layout); a copy."""
        return self._theta.copy()

    def set_model_parameters(self, theta: np.ndarray | None) -> None:
        """Replace the model's torque-law parameters by theta (None: the parameters' own), e.g. an online
        estimate (control/adaptation.py), from the next step on (the NLP parameter theta; kept across
        reset). Checked against params.PLAUSIBLE_RANGES (pneumatics.ArmPneumatics.check_torque_parameters)."""
        pn = self.dynamics.pneumatics
        self._theta = self.tr.theta0.copy() if theta is None else pn.check_torque_parameters(theta)

    def _stage_function(self, codegen: bool, cache_dir: str | None):
        """The per-node stage Jacobian, compiled when asked (nmpc_arm.codegen.CompileResult)."""
        from ..codegen import compile_function

        return compile_function(self.tr.stage_jacobian(), cache=cache_dir, opt_level="-O1", enabled=bool(codegen))

    def _build_solver(self, options: dict, mode_options: dict, label: str) -> ca.Function:
        opts = {k: v for k, v in options.items() if k != "ipopt"}
        ipopt = {**DEFAULT_IPOPT, **mode_options, **dict(options.get("ipopt", {}))}
        if self.max_solve_time_s is not None:
            ipopt.setdefault("max_wall_time", self.max_solve_time_s)
        opts = {"print_time": False, "error_on_fail": False, "hess_lag": self.tr.hess_lag(),
                "jac_g": self.tr.jac_g(self.codegen_info.function), **opts, "ipopt": ipopt}
        nlp = {"x": self.tr.w, "p": self.tr.p_nlp, "f": self.tr.f, "g": self.tr.g}
        try:
            return ca.nlpsol(f"coupled_nmpc_{label}", self.solver_name, nlp, opts)
        except RuntimeError as exc:
            msg = str(exc)
            for marker, where in (("Unknown option:", ""), ("No such IPOPT option:", "['ipopt']")):
                if marker in msg:
                    bad = msg.split(marker)[1].split()[0]
                    value = options.get(bad) if not where else ipopt.get(bad)
                    raise ParameterError(f"solver_options{where}['{bad}']", value,
                                         "a casadi.nlpsol option name (Ipopt's under 'ipopt')", "CoupledNmpc") from None
            raise

    # ------------------------------------------------------------------ Controller protocol
    def reset(self, estimate: StateEstimate, u_prev_kpa: np.ndarray | None = None) -> None:
        """Forget plans and warm starts; u_prev_kpa (nu,) is the command in force (default: the
        measured pressures, clipped to the command box)."""
        base = check_reset(self.params, estimate, u_prev_kpa)
        base = estimate.p_kpa if base is None else base
        self._u_prev = np.clip(np.asarray(base, dtype=float).reshape(-1), self.limits.p_min_kpa, self.limits.p_max_kpa)
        self._warm, self._plan, self._plan_age = None, None, 0

    def step(self, t_s: float, estimate: StateEstimate, goal_rad: np.ndarray) -> ControlStep:
        """Solve the NMPC from `estimate` towards goal_rad (na,); returns the command for this period."""
        t0 = time.perf_counter()
        check_estimate(self.params, estimate)
        goal = check_goal(self.params, goal_rad)
        if self._u_prev is None:
            self.reset(estimate)
        x0 = estimate.state_vector()
        u_prev = self._u_prev
        solver = self._solver_cold if self._warm is None else self._solver_warm
        try:
            lbw, ubw, lbg, ubg = self.tr.bounds(x0, u_prev)
            args = {"lbx": lbw, "ubx": ubw, "lbg": lbg, "ubg": ubg, "p": self._nlp_parameters(goal)}
            if self._warm is None:
                args["x0"] = self.tr.constant_guess(x0, u_prev)
            else:
                w, lam_w, lam_g = self._warm
                args.update(x0=w[self._shift_w], lam_x0=lam_w[self._shift_w], lam_g0=lam_g[self._shift_g])
            with interrupt_guard():   # Ipopt takes a Ctrl-C as a solver exception: re-raised after it
                sol = solver(**args)
            stats = solver.stats()
            status, iters = str(stats.get("return_status", "unknown")), int(stats.get("iter_count", 0))
            w_opt = np.asarray(sol["x"], dtype=float).reshape(-1)
        except Exception as exc:  # any error inside the solver or its data: a reported fallback
            status, iters, w_opt, sol = f"error: {exc}"[:120], 0, None, None
        elapsed = time.perf_counter() - t0
        ok = status in _SUCCESS and w_opt is not None and bool(np.all(np.isfinite(w_opt)))
        timed_out = self.max_solve_time_s is not None and elapsed > self.max_solve_time_s
        if ok and not timed_out:
            self._warm = (w_opt, np.asarray(sol["lam_x"]).reshape(-1), np.asarray(sol["lam_g"]).reshape(-1))
            x_pred, u_plan = self.tr.unpack(w_opt)
            self._plan, self._plan_age = (x_pred, u_plan), 0
            u_raw, fallback, text = u_plan[0], False, "ok"
        else:
            reason = "time-out" if (ok and timed_out) else status
            self._warm = None
            u_raw, x_pred, fallback, text = self._fallback(reason)
        u, _ = self.limits.enforce(u_raw, u_prev)
        if not fallback and np.max(np.abs(u - u_raw)) > 1e-6:  # beyond Ipopt's bound relaxation
            text = "ok (command clipped to limits)"
        self._u_prev = u
        return ControlStep(u_kpa=u, x_pred=x_pred, status=text, solve_time_s=time.perf_counter() - t0,
                           iterations=iters, fallback_used=fallback,
                           info={"solver_status": status, "warm_start": solver is self._solver_warm,
                                 "u_plan_kpa": None if fallback else u_plan.copy()})

    def _nlp_parameters(self, goal: np.ndarray) -> np.ndarray:
        """The NLP's parameter vector: goal, tau_ext, theta and, with the terminal cost, vec(P) and z_ref."""
        if self._terminal is None:
            return np.concatenate([goal, self._tau_ext, self._theta])
        P = self._terminal.tail(goal, self._tau_ext).P
        return np.concatenate([goal, self._tau_ext, self._theta, P.reshape(-1, order="F"),
                               self._terminal.reference(goal, self._tau_ext)])

    def _fallback(self, reason: str):
        """The shifted previous plan while it lasts, else hold the previous command."""
        if self._plan is not None:
            x_pred, u_plan = self._plan
            self._plan_age += 1
            if self.grid.uniform:
                k = int(self._plan_age * self.dt_s / self.step_s + 1e-9)
            else:
                k = self.grid.stage_at(self._plan_age * self.dt_s)
            if k < len(u_plan):
                return u_plan[k], x_pred[k:], True, f"fallback: shifted previous plan ({reason})"
        return self._u_prev.copy(), None, True, f"fallback: holding previous command ({reason})"
