"""Real-time iteration (RTI) NMPC of the whole arm: one Gauss–Newton SQP iteration per control step.

The optimal control problem is the coupled NMPC's: state x = [q, v, p] (nmpc_arm.pneumatics layout),
input u = Pd, the ArmDynamics model integrated with RK4 over each step, the MpcWeights least-squares
cost (Q·(q_goal − q)² on the actuated joints, R·q̇² on all joints, S·(P − P_T)², du_weight·ΔPd²),
Pd within [p_min, p_max], |ΔPd| ≤ slew·dt per step, joint limits softened by slacks.

How one step is split (docs/realtime.md has the figures and the reasons):
  preparation (right after a command is sent, before the next estimate): shift the previous plan,
    evaluate the compiled per-stage RK4 step and its Jacobians at every stage in one call (multiple
    shooting), and condense the linearised problem onto the input-rate variables. The condensed QP
    is affine in the initial state x0 and in the goal, so everything but two mat-vecs is done here.
  feedback (when the estimate arrives): gradient and joint-limit bounds from x0 and the goal
    (mat-vecs), one hot-started dense active-set QP (qpOASES), first command through
    CommandLimits.enforce. This is the measurement→command latency.

Inputs are parametrised by their per-step rates r_k = Pd[k] − Pd[k−1], held over blocks of steps
(move blocking; blocks=None gives one block per step, i.e. no blocking): the slew limit is a simple
bound on the rates, the pressure limits hold at every step because Pd is piecewise linear and is
checked at each block end, and the previous command enters as a constant, so no state augmentation is
needed. One slack per joint and side softens the joint limits over the whole horizon (exact L∞ penalty).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..codegen import OPT_LEVELS, CompileResult, compile_function
from ..errors import ParameterError
from ..params import ArmParams
from ..pneumatics import ArmPneumatics
from ..signals import ControlStep, StateEstimate
from .base import CommandLimits, check_estimate, check_goal
from .nmpc import Transcription
from .weights import MpcWeights

QP_SOLVERS = ("qpoases",)


@dataclass(frozen=True)
class RtiOptions:
    """horizon_steps N; blocks: steps per input-rate block (sum = N; None = no blocking);
    compile/opt_level/cache_dir: C code generation of the
    stage Jacobians (see nmpc_arm.codegen); slack_max_rad [rad]: bound on the joint-limit slacks;
    qp_solver: 'qpoases' (dense, hot-started active set)."""

    horizon_steps: int = 20
    blocks: tuple[int, ...] | None = (1, 1, 2, 4, 4, 8)
    compile: bool = True
    opt_level: str = "-O1"
    cache_dir: str | None = None
    slack_max_rad: float = 1.0
    qp_solver: str = "qpoases"

    def __post_init__(self) -> None:
        if not (isinstance(self.horizon_steps, int) and self.horizon_steps >= 1):
            raise ParameterError("horizon_steps", self.horizon_steps, "an integer >= 1", "RtiOptions")
        if self.blocks is not None:
            blocks = tuple(self.blocks)
            if not blocks or any((not isinstance(b, int)) or b < 1 for b in blocks):
                raise ParameterError("blocks", self.blocks, "positive integers", "RtiOptions")
            if sum(blocks) != self.horizon_steps:
                raise ParameterError("blocks", self.blocks, f"summing to horizon_steps = {self.horizon_steps}",
                                     "RtiOptions")
            object.__setattr__(self, "blocks", blocks)
        if self.opt_level not in OPT_LEVELS:
            raise ParameterError("opt_level", self.opt_level, f"one of {OPT_LEVELS}", "RtiOptions")
        if not (np.isfinite(self.slack_max_rad) and self.slack_max_rad > 0):
            raise ParameterError("slack_max_rad", self.slack_max_rad, "> 0 rad", "RtiOptions")
        if self.qp_solver not in QP_SOLVERS:
            raise ParameterError("qp_solver", self.qp_solver, f"one of {QP_SOLVERS}", "RtiOptions")

    @property
    def block_sizes(self) -> tuple[int, ...]:
        return self.blocks if self.blocks is not None else (1,) * self.horizon_steps


@dataclass
class _Prepared:
    """The condensed QP of one step, affine in x0 (nx,) and the goal (na,)."""

    H: np.ndarray          # (nz, nz)
    g0: np.ndarray         # (nz,)   g = g0 + Gx x0 − Gg goal
    Gx: np.ndarray         # (nz, nx)
    Gg: np.ndarray         # (nz, na)
    A: np.ndarray          # (nz, m) transposed constraint matrix; rows: joint limits (N·n), then
    #                        pressure limits at block ends (nb·nu)
    lbA0: np.ndarray       # (m,)    bounds = lbA0 − Tq·x0 on the joint rows (constant elsewhere)
    ubA0: np.ndarray
    c: np.ndarray          # (N+1, nx) x_k = c_k + S_k z + T_k x0
    S: np.ndarray          # (N+1, nx, nz)
    T: np.ndarray          # (N+1, nx, nx)
    u_prev: np.ndarray     # (nu,) the command in force when the QP was built
    model_s: float = 0.0
    condense_s: float = 0.0
    Tq: np.ndarray | None = None   # (N·n, nx) joint-angle rows of T


@dataclass
class BuildInfo:
    """How the stage functions were obtained: compile result, and construction time [s]."""

    stage: CompileResult
    build_time_s: float
    extra: dict = field(default_factory=dict)


class RealtimeNmpc:
    """Whole-arm NMPC by real-time iteration (Controller protocol, control/base.py).

    params: the arm; dt_s [s] controller period; weights: MpcWeights; payload_kg [kg]: payload at the
    end effector in the model; options: RtiOptions. Construction builds (or loads from the cache) the
    compiled stage function; nothing is compiled at import time.
    """

    name = "nmpc-rti"

    def __init__(self, params: ArmParams, dt_s: float = 1.0 / 300.0, weights: MpcWeights | None = None,
                 payload_kg: float = 0.0, options: RtiOptions | None = None) -> None:
        from ..dynamics import ArmDynamics

        t0 = time.perf_counter()
        if not (np.isfinite(dt_s) and dt_s > 0):
            raise ParameterError("dt_s", dt_s, "> 0 s", "RealtimeNmpc")
        self.params, self.dt_s = params, float(dt_s)
        self.weights = weights if weights is not None else MpcWeights()
        self.options = opt = options if options is not None else RtiOptions()
        self.payload_kg = float(payload_kg)
        self.dynamics = ArmDynamics(params, self.payload_kg)
        pn = ArmPneumatics(params)
        self.n, self.na, self.nx, self.nu = pn.n, pn.na, pn.nx, pn.nu
        self.N = opt.horizon_steps
        self.limits = CommandLimits.of(params, self.dt_s)
        self._act = np.array(params.actuated_indices, dtype=int)
        self._qmin, self._qmax = params.q_limits_rad

        # The optimal control problem is the coupled NMPC's transcription (same model, cost, limits).
        self.tr = Transcription(self.dynamics, self.N, self.dt_s, self.dt_s, self.weights)
        self._p_decay, self._p_gain = self.tr.p_decay, self.tr.p_gain
        # Per node: the inverse-dynamics residual and its dense Jacobian wrt [x; a], mapped over the
        # N+1 nodes in one compiled call.
        x, a = ca.SX.sym("x", self.nx), ca.SX.sym("a", self.n)
        res = self.tr.residual(x, a)
        node = ca.Function("rti_node", [x, a], [res, ca.densify(ca.jacobian(res, ca.vertcat(x, a)))])
        res_c = compile_function(node.map(self.N + 1, "serial"), cache=opt.cache_dir, opt_level=opt.opt_level,
                                 enabled=opt.compile)
        self._stage = res_c.function
        self._stage_buf, self._stage_eval = self._stage.buffer()
        self._xs_in = np.zeros((self.N + 1, self.nx))   # row-major (N+1, nx) == column-major (nx, N+1)
        self._as_in = np.zeros((self.N + 1, self.n))
        self._res_out = np.zeros((self.N + 1, self.n))
        self._jac_out = np.zeros((self.N + 1, self.nx + self.n, self.n))
        for i, arr in enumerate((self._xs_in, self._as_in)):
            self._stage_buf.set_arg(i, memoryview(arr))
        for i, arr in enumerate((self._res_out, self._jac_out)):
            self._stage_buf.set_res(i, memoryview(arr))

        # Block structure: E[k] (nb,) = steps of each block within 0..k; u_k = u_prev + kron(E[k], I) z.
        sizes = opt.block_sizes
        self.nb = len(sizes)
        owner = np.repeat(np.arange(self.nb), sizes)
        self._E = np.zeros((self.N, self.nb))
        for k in range(self.N):
            for j in range(k + 1):
                self._E[k, owner[j]] += 1.0
        self._block_ends = np.cumsum(sizes) - 1
        self._block_len = np.asarray(sizes, dtype=float)
        self.nzr = self.nb * self.nu
        self.nz = self.nzr + 2 * self.n  # rates, then slacks s+ (n) and s- (n)

        # Stage cost weights (diagonal, per state) and references.
        w = self.weights
        wx = np.zeros(self.nx)
        wx[self._act] = w.q_weight
        wx[self.n:2 * self.n] = w.v_weight
        wx[2 * self.n:] = w.p_weight
        self._wx = wx
        self._xref0 = np.zeros(self.nx)
        self._xref0[2 * self.n:] = w.p_target_kpa
        reg = np.concatenate([np.repeat(2.0 * w.du_weight * self._block_len, self.nu),
                              np.full(2 * self.n, 2.0 * w.slack_weight)])
        self._reg = np.diag(reg)
        self._g_slack = np.concatenate([np.zeros(self.nzr), np.full(2 * self.n, w.slack_l1)])

        # Variable bounds (all finite) and the constant parts of the constraint matrix.
        slew = self.limits.slew_per_step_kpa
        self._lbx = np.concatenate([np.tile(-slew, self.nb), np.zeros(2 * self.n)])
        self._ubx = np.concatenate([np.tile(slew, self.nb), np.full(2 * self.n, opt.slack_max_rad)])
        self.m = self.N * self.n + self.nb * self.nu
        A = np.zeros((self.m, self.nz))
        for k in range(self.N):
            rows = slice(k * self.n, (k + 1) * self.n)
            A[rows, self.nzr:self.nzr + self.n] = -np.eye(self.n)        # q − s+ + s− within limits
            A[rows, self.nzr + self.n:] = np.eye(self.n)
        off = self.N * self.n
        for b, k in enumerate(self._block_ends):
            A[off + b * self.nu: off + (b + 1) * self.nu, :self.nzr] = np.kron(self._E[k], np.eye(self.nu))
        self._A_const = A

        hs = ca.Sparsity.dense(self.nz, self.nz)
        As = ca.Sparsity.dense(self.m, self.nz)
        self._qp = ca.conic("rti_qp", "qpoases", {"h": hs, "a": As},
                            {"printLevel": "none", "error_on_fail": False, "sparse": False})
        self._qp_buf, self._qp_eval = self._qp.buffer()
        shapes = {"h": (self.nz, self.nz), "g": (self.nz,), "a": (self.nz, self.m), "lba": (self.m,),
                  "uba": (self.m,), "lbx": (self.nz,), "ubx": (self.nz,), "x": (self.nz,)}
        self._qp_io = {k: np.zeros(v) for k, v in shapes.items()}
        self._qp_io["lbx"][:], self._qp_io["ubx"][:] = self._lbx, self._ubx
        for k in ("h", "g", "a", "lba", "uba", "lbx", "ubx"):
            self._qp_buf.set_arg(self._qp.index_in(k), memoryview(self._qp_io[k]))
        self._qp_buf.set_res(self._qp.index_out("x"), memoryview(self._qp_io["x"]))
        self.build = BuildInfo(res_c, time.perf_counter() - t0)
        self._prep: _Prepared | None = None
        self._plan: np.ndarray | None = None     # (N, nu) last planned commands, [0] = next to send
        self._xbar: np.ndarray | None = None
        self._abar: np.ndarray | None = None
        self._u_prev: np.ndarray | None = None
        self._x_pred: np.ndarray | None = None
        self._a_pred: np.ndarray | None = None
        self._x0: np.ndarray | None = None

    def _qp_stats(self) -> dict:
        """Solver statistics of the buffered QP call (its own memory slot)."""
        for mem in (1, 0):
            try:
                return self._qp.stats(mem)
            except RuntimeError:
                continue
        return {}

    # ------------------------------------------------------------------ protocol
    def reset(self, estimate: StateEstimate, u_prev_kpa: np.ndarray | None = None) -> None:
        """Forget plans; linearise around holding the state estimate; u_prev_kpa (nu,) the command in
        force (default: the measured pressures, clipped to the limits)."""
        check_estimate(self.params, estimate)
        x0 = estimate.state_vector()
        u_prev = np.asarray(estimate.p_kpa if u_prev_kpa is None else u_prev_kpa, dtype=float).reshape(-1)
        u_prev = np.clip(u_prev, self.limits.p_min_kpa, self.limits.p_max_kpa)
        self._u_prev = u_prev
        self._xbar = np.tile(x0, (self.N + 1, 1))
        self._abar = np.zeros((self.N + 1, self.n))
        self._plan, self._x_pred, self._prep, self._x0 = None, None, None, x0
        self.prepare()

    def step(self, t_s: float, estimate: StateEstimate, goal_rad: np.ndarray) -> ControlStep:
        """Feedback (solve the prepared QP for this estimate and goal), then prepare the next step."""
        t0 = time.perf_counter()
        goal = check_goal(self.params, goal_rad)
        check_estimate(self.params, estimate)
        if self._prep is None:
            self.reset(estimate)
        out = self.feedback(estimate.state_vector(), goal)
        t1 = time.perf_counter()
        prep = self.prepare()
        t2 = time.perf_counter()
        info = dict(out.info)
        info.update(prepare_s=t2 - t1, model_s=prep.model_s, condense_s=prep.condense_s)
        info["overhead_s"] = (t2 - t0) - info["model_s"] - info["condense_s"] - info["qp_s"]
        return ControlStep(out.u_kpa, out.x_pred, out.status, t2 - t0, 1, out.fallback_used, info)

    def converge(self, x0: np.ndarray, goal_rad: np.ndarray, iterations: int = 10) -> ControlStep:
        """Several SQP iterations for one instant (same x0, same command in force), e.g. to compare the
        RTI problem with a fully converged solver. Leaves the controller prepared at the last iterate."""
        goal = check_goal(self.params, goal_rad)
        u_prev = self._u_prev.copy()
        out = None
        for _ in range(int(iterations)):
            self._u_prev = u_prev.copy()
            self.prepare(shift=False)
            out = self.feedback(x0, goal)
        self._u_prev = u_prev
        return out

    # ------------------------------------------------------------------ the two phases
    def feedback(self, x0: np.ndarray, goal_rad: np.ndarray) -> ControlStep:
        """Feedback phase: the command for the measured state x0 (nx,) and goal (na,) from the prepared
        QP. Stores the solution so prepare() can shift it. info: latency_s, qp_s, qp_iterations."""
        t0 = time.perf_counter()
        pr = self._prep
        x0 = np.asarray(x0, dtype=float).reshape(-1)
        qb = self._qp_io
        np.add(pr.g0, self._g_slack, out=qb["g"])
        qb["g"] += pr.Gx @ x0
        qb["g"] -= pr.Gg @ goal_rad
        nq = self.N * self.n
        dq = pr.Tq @ x0
        qb["lba"][:] = pr.lbA0
        qb["uba"][:] = pr.ubA0
        qb["lba"][:nq] -= dq
        qb["uba"][:nq] -= dq
        qb["h"][:] = pr.H
        qb["a"][:] = pr.A
        tq = time.perf_counter()
        self._qp_eval()
        stats = self._qp_stats()
        qp_s = time.perf_counter() - tq
        z = qb["x"].copy()
        ok = bool(stats.get("success", False)) and bool(np.all(np.isfinite(z)))
        if ok:
            u_all = pr.u_prev + np.einsum("kb,bi->ki", self._E, z[:self.nzr].reshape(self.nb, self.nu))
            x_pred = pr.c + pr.S @ z + pr.T @ x0
            status, fallback = "ok", False
            self._plan = u_all
            self._x_pred = x_pred
            self._a_pred = self._alpha + np.einsum("kij,kj->ki", self._K, x_pred)
        else:
            x_pred = None
            if self._plan is not None and len(self._plan) > 1:
                self._plan = self._plan[1:]
                u_all, status = self._plan, f"fallback: shifted previous plan (qp: {stats.get('return_status')})"
            else:
                self._plan = None
                u_all, status = np.tile(pr.u_prev, (self.N, 1)), f"fallback: hold (qp: {stats.get('return_status')})"
            self._x_pred = None
            fallback = True
        u, changed = self.limits.enforce(u_all[0], pr.u_prev)
        self._u_prev = u
        self._x0 = x0
        info = {"latency_s": time.perf_counter() - t0, "qp_s": qp_s,
                "qp_iterations": int(stats.get("iter_count", -1)), "enforce_changed": changed,
                "slack_max_rad": float(z[self.nzr:].max()) if ok else float("nan")}
        return ControlStep(u, x_pred, status, time.perf_counter() - t0, 1, fallback, info)

    def prepare(self, shift: bool = True) -> _Prepared:
        """Preparation phase: shift the last solution, linearise the inverse-dynamics residual at every
        node (one compiled call), eliminate the accelerations (a = alpha_k + K_k·x from the linearised
        residual, M(q) invertible), solve the trapezoidal rule for x_{k+1} (affine in x_k, u_k) and
        condense the QP onto the rate blocks for the next feedback. shift=False re-linearises at the
        last solution itself (a further SQP iteration for the same instant, used to converge)."""
        N, nx, nu, n, h = self.N, self.nx, self.nu, self.n, self.dt_s
        u_prev = self._u_prev
        if self._prep is not None and self._x_pred is not None:
            xp, ap = self._x_pred, self._a_pred
            self._xbar = np.vstack([xp[1:], xp[-1:]]) if shift else xp.copy()
            self._abar = np.vstack([ap[1:], ap[-1:]]) if shift else ap.copy()
        elif self._prep is not None:
            self._xbar = np.tile(self._x0, (N + 1, 1))
            self._abar = np.zeros((N + 1, n))
        t0 = time.perf_counter()
        self._xs_in[:] = self._xbar
        self._as_in[:] = self._abar
        self._stage_eval()
        t1 = time.perf_counter()
        R = self._res_out                       # (N+1, n)
        J = self._jac_out.transpose(0, 2, 1)    # (N+1, n, nx + n), stored column-major
        Jx, Ja = J[:, :, :nx], J[:, :, nx:]
        sol = np.linalg.solve(Ja, np.concatenate(
            [Jx, (R - np.einsum("kij,kj->ki", Jx, self._xbar))[:, :, None]], axis=2))
        K = -sol[:, :, :nx]                                   # a_k = alpha_k + K_k x_k
        alpha = self._abar - sol[:, :, nx]
        # trapezoid: [I, -h/2 I; -h/2 Kq', I - h/2 Kv'] [q'; v'] = Lx x + Lu u + l  (vectorised over k)
        K1 = K[1:]
        Kq, Kv, Kp = K1[:, :, :n], K1[:, :, n:2 * n], K1[:, :, 2 * n:]
        eye = np.eye(n)
        My = np.zeros((N, 2 * n, 2 * n))
        My[:, :n, :n] = eye
        My[:, :n, n:] = -0.5 * h * eye
        My[:, n:, :n] = -0.5 * h * Kq
        My[:, n:, n:] = eye - 0.5 * h * Kv
        rhs = np.zeros((N, 2 * n, nx + nu + 1))
        rhs[:, :n, :n] = eye
        rhs[:, :n, n:2 * n] = 0.5 * h * eye
        rhs[:, n:, n:2 * n] = eye
        rhs[:, n:, :nx] += 0.5 * h * K[:-1]
        rhs[:, n:, 2 * n:nx] += 0.5 * h * Kp * self._p_decay
        rhs[:, n:, nx:nx + nu] = 0.5 * h * Kp * self._p_gain
        rhs[:, n:, nx + nu] = 0.5 * h * (alpha[:-1] + alpha[1:])
        Y = np.linalg.solve(My, rhs)
        Ad = np.zeros((N, nx, nx))
        Bd = np.zeros((N, nx, nu))
        cd = np.zeros((N, nx))
        Ad[:, :2 * n, :] = Y[:, :, :nx]
        Ad[:, 2 * n:, 2 * n:] = np.diag(self._p_decay)
        Bd[:, :2 * n, :] = Y[:, :, nx:nx + nu]
        Bd[:, 2 * n:, :] = np.diag(self._p_gain)
        cd[:, :2 * n] = Y[:, :, nx + nu]
        # Condense: Z_k = [S_k | T_k | c_k] with x_k = S_k z + T_k x0 + c_k, one mat-mat product per stage.
        nz, nzr = self.nz, self.nzr
        Z = np.zeros((N + 1, nx, nz + nx + 1))
        Z[0, :, nz:nz + nx] = np.eye(nx)
        E = self._E
        for k in range(N):
            B_ = Bd[k]
            np.matmul(Ad[k], Z[k], out=Z[k + 1])
            Z[k + 1, :, :nzr].reshape(nx, self.nb, nu)[...] += E[k][None, :, None] * B_[:, None, :]
            Z[k + 1, :, -1] += B_ @ u_prev + cd[k]
        Zb = Z[1:].reshape(N * nx, nz + nx + 1)
        W = np.tile(self._wx, N)
        ZW = (Zb * W[:, None]).T
        M = 2.0 * (ZW[:nz] @ Zb)                          # [SᵀWS | SᵀWT | SᵀWc]
        H = M[:, :nz] + self._reg
        Gx = np.ascontiguousarray(M[:, nz:nz + nx])
        g0 = M[:, -1] - 2.0 * ZW[:nz] @ np.tile(self._xref0, N)
        Gg = 2.0 * ZW[:nz].reshape(nz, N, nx)[:, :, self._act].sum(axis=1)
        S, T, c = Z[:, :, :nz], Z[:, :, nz:nz + nx], Z[:, :, -1]
        A = self._A_const.copy()
        nq = N * n
        A[:nq, :] += S[1:, :n, :].reshape(nq, nz)
        A = np.ascontiguousarray(A.T)   # raw memory = A column-major, as the QP buffer reads it
        cq = c[1:, :n].reshape(-1)
        lbA0 = np.concatenate([np.tile(self._qmin, N) - cq, np.tile(self.limits.p_min_kpa - u_prev, self.nb)])
        ubA0 = np.concatenate([np.tile(self._qmax, N) - cq, np.tile(self.limits.p_max_kpa - u_prev, self.nb)])
        t2 = time.perf_counter()
        self._prep = _Prepared(np.ascontiguousarray(H), g0, Gx, Gg, A, lbA0, ubA0, c, S, T, u_prev.copy(),
                               t1 - t0, t2 - t1, np.ascontiguousarray(T[1:, :n, :]).reshape(nq, nx))
        self._K, self._alpha = K, alpha
        return self._prep
