"""Real-time iteration (RTI) NMPC of the whole arm: one Gauss–Newton SQP iteration per control step.

The optimal control problem is the coupled NMPC's (nmpc_arm.control.nmpc.Transcription): state
x = [q, v, p] (nmpc_arm.pneumatics layout), input u = Pd, the inverse-dynamics residual
rnea(q, v, a) − τ_pneu(q, v, p) = 0 at every node, the trapezoidal rule for q, v and the exact
zero-order hold for p between nodes, the MpcWeights least-squares cost summed over k = 1..N, Pd within
[p_min, p_max], |ΔPd| ≤ slew·dt per step, joint limits softened by slacks. The nodes lie on the settings'
grid (control/grid.py: uniform, or graded stage lengths with node weights, per-stage slew and an
interpolated shift), optionally with the LQR terminal cost of control/terminal.py (in the condensed
Hessian and gradient, P once per goal).

How one step is split (docs/realtime.md has the figures and the reasons):
  preparation (right after a command is sent, before the next estimate), two compiled C calls and no
    numpy linear algebra: 'model' linearises the residual at every node, eliminates the accelerations
    (a_k = α_k + K_k x_k) and solves the trapezoidal rule for the stage maps x_{k+1} = Y_k [x_k; u_k; 1];
    'condense' runs the condensing recursion and builds the QP's Hessian, gradient, constraint matrix
    and bounds. The condensed QP is affine in the initial state x0 and in the goal.
  feedback (when the estimate arrives): gradient and joint-limit bounds from x0 and the goal
    (three small mat-vecs), one hot-started dense active-set QP (qpOASES), the first command through
    CommandLimits.enforce. This is the measurement→command latency. A third compiled call ('rollout')
    then forms the predicted trajectory the next preparation linearises around.

Inputs are parametrised by their per-step rates r_k = Pd[k] − Pd[k−1], held over blocks of steps
(move blocking; blocks=None gives one block per step, i.e. no blocking): the slew limit is a simple
bound on the rates, the pressure limits hold at every step because Pd is piecewise linear and is
checked at each block end, and the previous command enters as a constant, so no state augmentation is
needed. One slack per joint and side softens the joint limits over the whole horizon (exact L∞
penalty), where CoupledNmpc has one per node: both give the same plan while the plan keeps to the
limits (the slacks are zero); a plan pushed past a limit is penalised by its largest excess here and
by the sum of excesses there.

The pressure dynamics are linear and time-invariant, so their part of the prediction (and of the
Hessian and gradient) is computed once at construction; per step only the q, v rows are condensed.
The compiled code has no BLAS calls, so no BLAS thread pool runs during a step.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..codegen import CompileResult, compile_function
from ..errors import NmpcArmError, NonFiniteError, ShapeError, check_vector
from ..params import ArmParams
from ..pneumatics import ArmPneumatics, zoh_step
from ..quiet import silenced_stdout
from ..signals import ControlStep, StateEstimate
from .base import CommandLimits, check_estimate, check_goal, check_mpc_settings, check_reset
from .nmpc import Transcription
from .settings import MpcSettings, RtiSettings
from .terminal import LqrTerminalCost
from .weights import MpcWeights


@dataclass
class BuildInfo:
    """How the compiled functions were obtained (stage = the model function; extra: 'condense',
    'rollout' CompileResults) and the construction time [s]."""

    stage: CompileResult
    build_time_s: float
    extra: dict = field(default_factory=dict)


@dataclass(frozen=True)
class _PressurePart:
    """The constant pressure prediction (RealtimeNmpc._pressure_prediction): blk[k] (nu, nzr) maps the
    rates to u_k − u_prev; ZpR[k] (nu, nzr) the rates to p_k (k = 0..N); the pressure cost's Hessian Hp
    (nzr, nzr) and its gradient terms Gxp (nzr, nx) on x0, Gup (nzr, nu) on u_prev, gp0 (nzr,) constant."""

    blk: list
    ZpR: list
    Hp: np.ndarray
    Gxp: np.ndarray
    Gup: np.ndarray
    gp0: np.ndarray


class _Buffers:
    """Preallocated numpy arrays bound to a casadi Function's buffer: args/res by name, Fortran order
    (casadi's column-major layout), so an output can be another function's input without a copy."""

    def __init__(self, fun: ca.Function, arrays: dict[str, np.ndarray]) -> None:
        self.buf, self.eval = fun.buffer()
        self.arrays = arrays
        for i in range(fun.n_in()):
            self.buf.set_arg(i, _flat(arrays[fun.name_in(i)]))
        for i in range(fun.n_out()):
            self.buf.set_res(i, _flat(arrays[fun.name_out(i)]))


def _flat(arr: np.ndarray) -> memoryview:
    """A flat view of a Fortran-ordered array's memory (what casadi's buffers read and write)."""
    flat = arr.reshape(-1, order="F")
    if not np.shares_memory(flat, arr):  # internal invariant: the buffers must alias the arrays
        raise AssertionError("buffer array is not Fortran-contiguous")
    return memoryview(flat)


def _f(*shape) -> np.ndarray:
    return np.zeros(shape, order="F")


class RealtimeNmpc:
    """Whole-arm NMPC by real-time iteration (Controller protocol and AcceptsDisturbance, control/base.py).

    params: the arm; weights: MpcWeights; settings: RtiSettings (control period dt_s = first prediction
    step, horizon N, stage_dt_s (a graded grid), terminal_cost, move blocking, known payload_kg at the end
    effector in the model, code generation, the QP solver), or the common MpcSettings.
    Construction builds (or loads from the cache) the compiled functions; nothing is compiled at import time.
    """

    name = "nmpc-rti"

    def __init__(self, params: ArmParams, weights: MpcWeights | None = None,
                 settings: MpcSettings | None = None) -> None:
        from ..dynamics import ArmDynamics

        t0 = time.perf_counter()
        self.settings = st = RtiSettings.coerce(settings)
        self.params, self.dt_s = params, float(st.dt_s)
        self.weights = weights if weights is not None else MpcWeights()
        check_mpc_settings(params, self.weights, self.dt_s, st.horizon)
        self.payload_kg = float(st.payload_kg)
        self.dynamics = ArmDynamics(params, self.payload_kg)
        pn = ArmPneumatics(params)
        self.n, self.na, self.nx, self.nu = pn.n, pn.na, pn.nx, pn.nu
        self._theta0 = pn.torque_parameters()   # the model's own torque-law parameters (set_model_parameters)
        self.N = st.horizon
        self.limits = CommandLimits.of(params, self.dt_s)
        self._act = np.array(params.actuated_indices, dtype=int)
        self._qmin, self._qmax = params.q_limits_rad
        # The optimal control problem is the coupled NMPC's transcription (same model, cost, limits, grid),
        # with first prediction step = control period.
        self.grid = st.grid
        self.tr = Transcription(self.dynamics, self.N, self.dt_s, self.dt_s, self.weights, grid=self.grid)
        if self.tr.h != self.dt_s:  # internal invariant: the first stage is the control period
            raise AssertionError("prediction step differs from the control period")
        self._shift = None if self.grid.uniform else self.grid.shift(self.dt_s)
        self._terminal = LqrTerminalCost(self.tr) if st.terminal_cost else None
        self._terminal_goal: np.ndarray | None = None   # the goal whose P the prepared QP holds

        sizes = st.block_sizes
        self.n_blocks = len(sizes)
        owner = np.repeat(np.arange(self.n_blocks), sizes)
        self._E = np.zeros((self.N, self.n_blocks))   # u_k = u_prev + Σ_b E[k, b] r_b
        for k in range(self.N):
            for j in range(k + 1):
                self._E[k, owner[j]] += 1.0
        self._block_ends = np.cumsum(sizes) - 1
        self._block_len = np.asarray(sizes, dtype=float)
        self.nzr = self.n_blocks * self.nu
        self.nz = self.nzr + 2 * self.n  # rates, then slacks s+ (n) and s- (n)
        self.m = self.N * self.n + self.n_blocks * self.nu
        self.nt = self.nx + self.nu      # the terminal state z_N = [x_N; u_{N-1}]
        self._node_scale = np.sqrt(self.grid.node_weights)   # sqrt(c_k) of nodes 1..N (all 1 when uniform)

        model_fn, condense_fn, feedback_fn, rollout_fn = self._functions()
        lib = {"cache": st.cache_dir, "enabled": st.codegen}
        res_m = compile_function(model_fn, opt_level=st.opt_level, **lib)
        res_c = compile_function(condense_fn, opt_level=st.condense_opt_level, **lib)
        res_f = compile_function(feedback_fn, opt_level=st.condense_opt_level, **lib)
        res_r = compile_function(rollout_fn, opt_level=st.opt_level, **lib)

        N, n, nx, nu, nz, m = self.N, self.n, self.nx, self.nu, self.nz, self.m
        ny = nx + nu + 1
        self._io = io = {
            "XB": _f(nx, N + 1), "AB": _f(n, N + 1), "K": _f(n, nx * (N + 1)), "AL": _f(n, N + 1),
            "Y": _f(2 * n, ny * N), "u_prev": _f(nu), "h": _f(nz, nz), "a": _f(m, nz),
            "ZwT": _f(*condense_fn.size_out("ZwT")), "goal": _f(self.na), "z": _f(nz), "x0": _f(nx),
            "XP": _f(nx, N + 1), "AP": _f(n, N + 1), "UP": _f(nu, N),
            "g": _f(nz), "lba": _f(m), "uba": _f(m), "tau_ext": _f(n), "theta": self._theta0.copy(),
            "lbx": np.concatenate([-self._rate_bounds(), np.zeros(2 * n)]),
            "ubx": np.concatenate([self._rate_bounds(), np.full(2 * n, st.slack_max_rad)]),
        }
        if self._terminal is not None:
            io["P_term"], io["z_ref"], io["TT"] = _f(self.nt, self.nt), _f(self.nt), _f(self.nzr, self.nt)
        self._model = _Buffers(res_m.function, io)
        self._condense = _Buffers(res_c.function, io)
        self._feedback = _Buffers(res_f.function, io)
        self._rollout = _Buffers(res_r.function, io)

        self._make_qp()
        self.build = BuildInfo(res_m, time.perf_counter() - t0, {"condense": res_c, "feedback": res_f,
                                                                   "rollout": res_r})
        self._prepared = False
        self._plan: np.ndarray | None = None     # (N, nu) last planned commands, [0] = next to send
        self._u_prev: np.ndarray | None = None   # the command in force
        self._have_pred = False                  # io['XP'], io['AP'] hold the last solution's prediction
        self._rollout_pending = False            # ... once the deferred rollout has run (prepare)
        self._x0: np.ndarray | None = None
        self._recover = False   # set after a failed step: the next step re-initialises (reset) first
        self._fail_streak = 0   # consecutive failed steps (a fresh QP on the 1st, 2nd, 4th, 8th, ...)

    def _rate_bounds(self) -> np.ndarray:
        """The bound (n_blocks·nu,) [kPa] on each block's per-stage rate: slew times the shortest time a
        change of the block may take (grid.slew_s: dt_s for the first stage, h_{k−1} after)."""
        if self.grid.uniform:
            return np.tile(self.limits.slew_per_step_kpa, self.n_blocks)
        starts = np.concatenate([[0], np.cumsum(self._block_len)[:-1]]).astype(int)
        ends = starts + self._block_len.astype(int)
        t = self.grid.slew_s(self.dt_s)
        slew = self.limits.slew_per_step_kpa / self.dt_s
        return np.concatenate([slew * t[a:b].min() for a, b in zip(starts, ends, strict=True)])

    def _make_qp(self, qp_options: dict | None = None) -> None:
        """The dense qpOASES QP bound to the preallocated arrays (its own memory: hot starts);
        qp_options: further casadi qpoases options (qpOASES's MPC-style settings saved < 5 % here)."""
        io, nz, m = self._io, self.nz, self.m
        hs, As = ca.Sparsity.dense(nz, nz), ca.Sparsity.dense(m, nz)
        with silenced_stdout():  # qpOASES's banner, printed by each solver object's constructor
            self._qp = ca.conic("rti_qp", "qpoases", {"h": hs, "a": As},
                                {"printLevel": "none", "error_on_fail": False, "sparse": False,
                                 "nWSR": self.settings.qp_max_iterations, **(qp_options or {})})
            self._qp_buf, self._qp_eval = self._qp.buffer()
        qp_io = {"h": io["h"], "g": io["g"], "a": io["a"], "lba": io["lba"], "uba": io["uba"], "lbx": io["lbx"],
                 "ubx": io["ubx"], "x": io["z"]}
        for k in ("h", "g", "a", "lba", "uba", "lbx", "ubx"):
            self._qp_buf.set_arg(self._qp.index_in(k), _flat(qp_io[k]))
        self._qp_buf.set_res(self._qp.index_out("x"), _flat(qp_io["x"]))
        self._qp_io = qp_io

    # ------------------------------------------------------------------ the compiled functions
    def _functions(self) -> tuple[ca.Function, ca.Function, ca.Function, ca.Function]:
        """The four functions of a step, with ny = nx + nu + 1 and Y_k the q, v rows of
        x_{k+1} = Y_k [x_k; u_k; 1] (the pressure rows are constant):
        model: (XB (nx, N+1), AB (n, N+1), tau_ext (n), theta (nθ)) -> (K (n, nx·(N+1)), AL (n, N+1),
        Y (2n, ny·N)), theta the torque-law parameters (set_model_parameters);
        condense: Y -> (h (nz, nz), a (m, nz), ZwT = (W^½ S)ᵀ (nzr, N·nk));
        feedback: (Y, u_prev, ZwT, x0, goal) -> (g, lba, uba);
        rollout: (Y, K, AL, u_prev, z, x0) -> (XP (nx, N+1), AP (n, N+1), UP (nu, N))."""
        pressure = self._pressure_prediction()
        wsel = self._tracking_weights()
        return (self._model_function(), self._condense_function(pressure, wsel),
                self._feedback_function(pressure, wsel), self._rollout_function())

    def _model_function(self) -> ca.Function:
        """Per node, the residual linearised at (XB, AB) solved for the acceleration, a = α + K x; per
        stage, the trapezoidal rule solved for the q, v rows of the stage map Y_k (one mapped function
        per run of equal stage lengths)."""
        N, n, nx = self.N, self.n, self.nx
        # model, per node: linearised residual R + Jx (x − x̄) + Ja (a − ā) = 0 → a = α + K x
        x, a, d = ca.SX.sym("x", nx), ca.SX.sym("a", n), ca.SX.sym("d", n)
        th = ca.SX.sym("th", self._theta0.size)  # torque-law parameters (set_model_parameters)
        res = self.tr.residual_with(x, a, th) - d   # d: known external joint torques (set_disturbance)
        J = ca.jacobian(res, ca.vertcat(x, a))
        Jx, Ja = J[:, :nx], J[:, nx:]
        sol = ca.solve(Ja, ca.horzcat(Jx, res - ca.mtimes(Jx, x)))
        node = ca.Function("rti_node", [x, a, d, th], [-sol[:, :nx], a - sol[:, nx]])
        XB, AB, TAU = ca.MX.sym("XB", nx, N + 1), ca.MX.sym("AB", n, N + 1), ca.MX.sym("tau_ext", n)
        TH = ca.MX.sym("theta", self._theta0.size)
        Kall, ALall = node.map(N + 1, "serial")(XB, AB, ca.repmat(TAU, 1, N + 1), ca.repmat(TH, 1, N + 1))
        parts, k0, runs = [], 0, self.grid.runs()
        for i, (h, count) in enumerate(runs):
            k1 = k0 + count
            name = "rti_stage" if len(runs) == 1 else f"rti_stage{i}"
            stage = self._stage_function(h, *self.tr.stage_zoh[k0], name)
            parts.append(stage.map(count, "serial")(Kall[:, nx * k0:nx * k1], ALall[:, k0:k1],
                                                    Kall[:, nx * (k0 + 1):nx * (k1 + 1)], ALall[:, k0 + 1:k1 + 1]))
            k0 = k1
        Yall = parts[0] if len(parts) == 1 else ca.horzcat(*parts)
        return ca.Function("rti_model", [XB, AB, TAU, TH], [Kall, ALall, Yall], ["XB", "AB", "tau_ext", "theta"],
                           ["K", "AL", "Y"])

    def _stage_function(self, h: float, D: np.ndarray, G: np.ndarray, name: str) -> ca.Function:
        """The q, v rows of one stage map Y (2n, ny) of length h [s] (pressure hold D, G) from the
        accelerations' linearisations at its two nodes."""
        n, nx, nu = self.n, self.nx, self.nu
        ny = nx + nu + 1
        # per stage: trapezoid q' = q + h/2 (v + v'), v' = v + h/2 (a + a'), a' = α' + K' x', p' = D p + G u
        K0, K1 = ca.SX.sym("K0", n, nx), ca.SX.sym("K1", n, nx)
        al0, al1 = ca.SX.sym("al0", n), ca.SX.sym("al1", n)
        Kq1, Kv1, Kp1 = K1[:, :n], K1[:, n:2 * n], K1[:, 2 * n:]
        I = ca.DM.eye(n)
        Mv = I - 0.5 * h * Kv1 - 0.25 * h * h * Kq1
        rhs = ca.horzcat(0.5 * h * (K0[:, :n] + Kq1), I + 0.5 * h * K0[:, n:2 * n] + 0.25 * h * h * Kq1,
                         0.5 * h * (K0[:, 2 * n:] + ca.mtimes(Kp1, ca.diag(D))), 0.5 * h * ca.mtimes(Kp1, ca.diag(G)),
                         0.5 * h * (al0 + al1))
        Yv = ca.solve(Mv, rhs)
        Yq = ca.horzcat(I, 0.5 * h * I, ca.DM.zeros(n, ny - 2 * n)) + 0.5 * h * Yv
        return ca.Function(name, [K0, al0, K1, al1], [ca.vertcat(Yq, Yv)])

    def _pressure_prediction(self) -> _PressurePart:
        """The constant pressure prediction p_k = ZpR[k] r + diag(D^k) p0 + P[k] ⊙ u_prev and its part of
        the cost summed over k = 1..N (numpy, computed once: the pressure model is linear, time-invariant)."""
        N, n, nx, nu, nzr = self.N, self.n, self.nx, self.nu, self.nzr
        zoh = self.tr.stage_zoh                                      # (D_k, G_k) per stage
        blk = [np.kron(self._E[k], np.eye(nu)) for k in range(N)]    # (nu, nzr): u_k − u_prev = blk[k] r
        ZpR, P = [np.zeros((nu, nzr))], [np.zeros(nu)]
        for k in range(N):
            ZpR.append(zoh_step(*zoh[k], ZpR[k], blk[k]))
            P.append(zoh_step(*zoh[k], P[k], 1.0))
        if self.grid.uniform:
            decay = [self.tr.p_decay ** k for k in range(N + 1)]
        else:
            decay = [np.prod([zoh[j][0] for j in range(k)], axis=0) * np.ones(nu) for k in range(N + 1)]
        w = self.weights
        wp = w.p_weight * np.concatenate([[0.0], self.grid.node_weights])   # node k's weight (1 when uniform)
        # p part of the cost, summed over k = 1..N: Hp, Gxp (p0 columns), gradient affine in u_prev
        Hp = sum(2.0 * wp[k] * ZpR[k].T @ ZpR[k] for k in range(1, N + 1))
        Gxp = np.zeros((nzr, nx))
        Gxp[:, 2 * n:] = sum(2.0 * wp[k] * ZpR[k].T * decay[k][None, :] for k in range(1, N + 1))
        Gup = sum(2.0 * wp[k] * ZpR[k].T * P[k][None, :] for k in range(1, N + 1))
        gp0 = sum(-2.0 * wp[k] * ZpR[k].T @ np.full(nu, w.p_target_kpa) for k in range(1, N + 1))
        return _PressurePart(blk, ZpR, Hp, Gxp, Gup, gp0)

    def _tracking_weights(self) -> np.ndarray:
        """Wsel (nk, 2n): the square roots of the q (actuated joints) and v weights on the q, v rows,
        only the rows with a nonzero weight (nk of them); node k's rows are sqrt(c_k)·Wsel
        (self._node_scale, grid.node_weights)."""
        n, w = self.n, self.weights
        wrow = np.concatenate([np.where(np.isin(np.arange(n), self._act), w.q_weight, 0.0), np.full(n, w.v_weight)])
        keep = np.flatnonzero(wrow > 0)
        nk = len(keep)
        Wsel = np.zeros((nk, 2 * n))
        Wsel[np.arange(nk), keep] = np.sqrt(wrow[keep])
        return Wsel

    def _condense_function(self, pressure: _PressurePart, Wsel: np.ndarray) -> ca.Function:
        """The condensing recursion over the stage maps Y: the QP's Hessian h, constraint matrix a and
        ZwT = (W^½ S)ᵀ, which the feedback call turns into the gradient."""
        N, n, nx, nu, n_blk, nzr = self.N, self.n, self.nx, self.nu, self.n_blocks, self.nzr
        ny, nk, w = nx + nu + 1, Wsel.shape[0], self.weights
        ZpR, blk = pressure.ZpR, pressure.blk
        Y = ca.MX.sym("Y", 2 * n, ny * N)
        sp = ca.sparsify
        # S_kᵀ (nzr, 2n): the q, v rows of x_k's sensitivity to the rates r, kept transposed so the long
        # dimension (rates) is the inner loop of casadi's products; the sparsity tracks causality. The
        # response to x0 and the constants (the free response) is formed in the feedback call.
        YT = Y.T                                                     # rows k·ny.. = Y_kᵀ
        ST = [ca.MX(nzr, 2 * n)]
        for k in range(N):
            YkT = YT[k * ny:(k + 1) * ny, :]
            ST.append(ca.mtimes(ST[k], YkT[:2 * n, :]) + ca.mtimes(sp(ca.DM(ZpR[k].T)), YkT[2 * n:nx, :])
                      + ca.mtimes(sp(ca.DM(blk[k].T)), YkT[nx:nx + nu, :]))
        sc = self._node_scale
        ZwT = ca.horzcat(*[ca.mtimes(ST[k], sp(ca.DM((sc[k - 1] * Wsel).T))) for k in range(1, N + 1)])   # (W^½ S)ᵀ
        # H = 2 SᵀWS by block columns: block b's rates act from step start_b on, so only the rows of later
        # stages enter, and only the upper block triangle is multiplied.
        starts = np.concatenate([[0], np.cumsum(self._block_len)[:-1]]).astype(int)
        cols, diag = [], []
        for b in range(n_blk):
            c0 = int(starts[b]) * nk                          # stages k >= start_b + 1
            hb = 2.0 * ca.mtimes(ZwT[:(b + 1) * nu, c0:], ZwT[b * nu:(b + 1) * nu, c0:].T)
            cols.append(ca.vertcat(hb, ca.MX((n_blk - b - 1) * nu, nu)))
            diag.append(hb[b * nu:, :])
        H_up = ca.horzcat(*cols)
        reg = np.diag(2.0 * w.du_weight * np.repeat(self._block_len, nu))
        H_r = H_up + H_up.T - ca.diagcat(*diag) + sp(ca.DM(pressure.Hp + reg))
        Hs = ca.diagcat(H_r, sp(ca.DM(np.diag(np.full(2 * n, 2.0 * w.slack_weight)))))
        slack_rows = sp(ca.DM(np.tile(np.hstack([-np.eye(n), np.eye(n)]), (N, 1))))
        p_rows = np.vstack([blk[k] for k in self._block_ends])
        A = ca.vertcat(ca.horzcat(ca.horzcat(*[ST[k][:, :n] for k in range(1, N + 1)]).T, slack_rows),
                       ca.horzcat(sp(ca.DM(p_rows)), ca.MX(n_blk * nu, 2 * n)))
        if self._terminal is None:
            return ca.Function("rti_condense", [Y], [ca.densify(e) for e in (Hs, A, ZwT)], ["Y"], ["h", "a", "ZwT"])
        # terminal cost (z_N − z_ref)ᵀ P (z_N − z_ref), z_N = T r + free: H += 2 Tᵀ P T (TT = Tᵀ, nzr × nt)
        P_term = ca.MX.sym("P_term", self.nt, self.nt)
        TT = ca.horzcat(ST[N], sp(ca.DM(ZpR[N].T)), sp(ca.DM(blk[N - 1].T)))
        Hs = Hs + ca.diagcat(2.0 * ca.mtimes(TT, ca.mtimes(P_term, TT.T)), ca.MX(2 * n, 2 * n))
        return ca.Function("rti_condense", [Y, P_term], [ca.densify(e) for e in (Hs, A, ZwT, TT)],
                           ["Y", "P_term"], ["h", "a", "ZwT", "TT"])

    def _feedback_function(self, pressure: _PressurePart, Wsel: np.ndarray) -> ca.Function:
        """The free response (r = 0) from x0, then the QP's gradient g and the joint-limit and pressure
        bounds lba, uba."""
        N, n, nx, nu, na, n_blk, nzr = self.N, self.n, self.nx, self.nu, self.na, self.n_blocks, self.nzr
        ny, nk, w = nx + nu + 1, Wsel.shape[0], self.weights
        zoh, sc = self.tr.stage_zoh, self._node_scale
        Y = ca.MX.sym("Y", 2 * n, ny * N)
        u_prev = ca.MX.sym("u_prev", nu)
        x0, goal = ca.MX.sym("x0", nx), ca.MX.sym("goal", na)
        ZwT_in = ca.MX.sym("ZwT", nzr, N * nk)
        xf, err, qf = x0, [], []
        ref = ca.vertcat(ca.MX(n, 1), ca.MX(n, 1))
        ref[self._act.tolist()] = goal
        for k in range(N):
            Yk = Y[:, k * ny:(k + 1) * ny]
            xf = ca.vertcat(ca.mtimes(Yk, ca.vertcat(xf, u_prev, 1)), zoh_step(*zoh[k], xf[2 * n:], u_prev))
            err.append(ca.mtimes(ca.DM(sc[k] * Wsel), xf[:2 * n] - ref))
            qf.append(xf[:n])
        g_r = 2.0 * ca.mtimes(ZwT_in, ca.vertcat(*err)) + ca.mtimes(ca.DM(pressure.Gxp), x0) \
            + ca.mtimes(ca.DM(pressure.Gup), u_prev) + ca.DM(pressure.gp0)
        args, names = [Y, u_prev, ZwT_in, x0, goal], ["Y", "u_prev", "ZwT", "x0", "goal"]
        if self._terminal is not None:   # + 2 Tᵀ P (z_free − z_ref), z_free = [x_N of r = 0; u_prev]
            TT, P_term = ca.MX.sym("TT", nzr, self.nt), ca.MX.sym("P_term", self.nt, self.nt)
            z_ref = ca.MX.sym("z_ref", self.nt)
            g_r = g_r + 2.0 * ca.mtimes(TT, ca.mtimes(P_term, ca.vertcat(xf, u_prev) - z_ref))
            args, names = args + [TT, P_term, z_ref], names + ["TT", "P_term", "z_ref"]
        g = ca.vertcat(g_r, ca.DM(np.full(2 * n, w.slack_l1)))
        qf = ca.vertcat(*qf)
        lba = ca.vertcat(ca.DM(np.tile(self._qmin, N)) - qf, ca.repmat(ca.DM(self.limits.p_min_kpa) - u_prev, n_blk))
        uba = ca.vertcat(ca.DM(np.tile(self._qmax, N)) - qf, ca.repmat(ca.DM(self.limits.p_max_kpa) - u_prev, n_blk))
        return ca.Function("rti_feedback", args, [g, lba, uba], names, ["g", "lba", "uba"])

    def _rollout_function(self) -> ca.Function:
        """The linearised prediction for a QP solution z from x0: states XP, accelerations AP, commands UP."""
        N, n, nx, nu, n_blk, nzr = self.N, self.n, self.nx, self.nu, self.n_blocks, self.nzr
        ny = nx + nu + 1
        zoh = self.tr.stage_zoh
        Y = ca.MX.sym("Y", 2 * n, ny * N)
        u_prev, x0 = ca.MX.sym("u_prev", nu), ca.MX.sym("x0", nx)
        K, AL = ca.MX.sym("K", n, nx * (N + 1)), ca.MX.sym("AL", n, N + 1)
        z = ca.MX.sym("z", self.nz)
        U = ca.repmat(u_prev, 1, N) + ca.mtimes(ca.reshape(z[:nzr], nu, n_blk), ca.DM(self._E.T))
        xs, acc = [x0], []
        for k in range(N + 1):
            acc.append(AL[:, k] + ca.mtimes(K[:, k * nx:(k + 1) * nx], xs[k]))
            if k < N:
                Yk = Y[:, k * ny:(k + 1) * ny]
                qv = ca.mtimes(Yk, ca.vertcat(xs[k], U[:, k], 1))
                xs.append(ca.vertcat(qv, zoh_step(*zoh[k], xs[k][2 * n:], U[:, k])))
        return ca.Function("rti_rollout", [Y, K, AL, u_prev, z, x0], [ca.horzcat(*xs), ca.horzcat(*acc), U],
                           ["Y", "K", "AL", "u_prev", "z", "x0"], ["XP", "AP", "UP"])

    # ------------------------------------------------------------------ read-only views (tests, tools)
    @property
    def plan(self) -> np.ndarray | None:
        """The last planned commands (N, nu) [kPa], row 0 the next to send (a copy; None without one)."""
        if self._rollout_pending:
            self._complete_rollout()
        return None if self._plan is None else self._plan.copy()

    @property
    def qp_data(self) -> dict[str, np.ndarray]:
        """The prepared QP and its last solution (copies): h, g, a, lba, uba, lbx, ubx, z, u_prev."""
        return {k: self._io[k].copy() for k in ("h", "g", "a", "lba", "uba", "lbx", "ubx", "z", "u_prev")}

    def rollout(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The linearised prediction of the prepared QP for a solution z (nz,): states (N+1, nx) and
        commands (N, nu) (the controller's own buffers are restored)."""
        io = self._io
        saved = {k: io[k].copy() for k in ("z", "XP", "AP", "UP")}
        try:
            io["z"][:] = np.asarray(z, dtype=float).reshape(-1)
            self._rollout.eval()
            return io["XP"].T.copy(), io["UP"].T.copy()
        finally:
            for k, v in saved.items():
                io[k][:] = v

    def solve_qp(self) -> None:
        """Solve the prepared QP into the controller's buffers (the one call of the QP solver; tests may
        replace it on an instance to inject solver faults)."""
        self._qp_eval()

    def _qp_stats(self) -> dict:
        """Solver statistics of the last buffered QP call (the buffer's own memory slot)."""
        return self._qp_buf.stats()

    def set_disturbance(self, tau_nm: np.ndarray) -> None:
        """Known external joint torques tau_nm (n,) [N·m] (e.g. a disturbance observer's estimate) added to
        the model: rnea(q, v, a) − τ_pneu − tau_ext = 0 over the whole horizon. It enters the linearisation,
        so it takes effect from the next preparation phase (the QP already prepared for this step keeps
        the previous value: one control period later, 3.3 ms at 300 Hz)."""
        tau = check_vector("tau_nm", tau_nm, self.n)
        self._io["tau_ext"][:] = tau

    @property
    def model_parameters(self) -> np.ndarray:
        """The torque-law parameters θ in the model (pneumatics.ArmPneumatics.torque_parameters layout:
        gamma0 (na), gamma1 (na) [N·m/kPa], k_stiff (n) [N·m/rad], k_stiff_quad (n) [N·m/rad³]); a copy."""
        return self._io["theta"].copy()

    def set_model_parameters(self, theta: np.ndarray | None) -> None:
        """Replace the model's torque-law parameters by theta (model_parameters layout; None: the parameters'
        own), e.g. an online estimate (control/adaptation.py). Checked like a parameter file: finite, gains
        > 0 and stiffness >= 0 within params.PLAUSIBLE_RANGES. Like set_disturbance it enters the
        linearisation, so it takes effect from the next preparation phase; kept across reset."""
        pn = self.dynamics.pneumatics
        self._io["theta"][:] = self._theta0 if theta is None else pn.check_torque_parameters(theta)

    # ------------------------------------------------------------------ protocol
    def reset(self, estimate: StateEstimate, u_prev_kpa: np.ndarray | None = None) -> None:
        """Forget plans and the QP's hot start (a run after reset is the run of a fresh controller with the
        same known disturbance, set_disturbance); linearise around holding the state estimate; u_prev_kpa
        (nu,) the command in force (default: the measured pressures, clipped to the limits)."""
        u_prev = check_reset(self.params, estimate, u_prev_kpa)
        x0 = estimate.state_vector()
        u_prev = estimate.p_kpa if u_prev is None else u_prev
        self._u_prev = np.clip(u_prev, self.limits.p_min_kpa, self.limits.p_max_kpa)
        self._recover, self._fail_streak = False, 0
        self._plan, self._have_pred, self._x0, self._rollout_pending = None, False, x0, False
        self._io["XB"][:] = x0[:, None]
        self._io["AB"][:] = 0.0
        self._make_qp()  # a fresh qpOASES memory: no hot start from the previous run's working set
        self._prepared = False
        self.prepare()

    def step(self, t_s: float, estimate: StateEstimate, goal_rad: np.ndarray) -> ControlStep:
        """Feedback (solve the prepared QP for this estimate and goal), then prepare the next step."""
        t0 = time.perf_counter()
        check_estimate(self.params, estimate)
        goal = check_goal(self.params, goal_rad)
        try:
            if not self._prepared:
                self.reset(estimate)
            elif self._recover:
                self._reinitialise(estimate)
            out = self._checked_feedback(estimate.state_vector(), goal)   # both checked above
            t1 = time.perf_counter()
            prep = self.prepare()
        except Exception as exc:  # a solver/evaluation error: hold, report, re-initialise next step
            return self._exception_step(t0, exc)
        self._note_outcome(out.fallback_used)
        t2 = time.perf_counter()
        info = dict(out.info)
        info.update(prepare_s=t2 - t1, **prep)
        info["overhead_s"] = (t2 - t0) - info["model_s"] - info["condense_s"] - info["qp_s"]
        return ControlStep(out.u_kpa, out.x_pred, out.status, t2 - t0, 1, out.fallback_used, info)

    def _reinitialise(self, estimate: StateEstimate) -> None:
        """After a failed step: a fresh QP (qpOASES's hot start may hold a broken working set) prepared
        around holding the current estimate; the last good plan is kept for further fallbacks. During a
        long run of failures the QP is rebuilt on failures 1, 2, 4, 8, ... only: bounded cost per step,
        and still a fresh solver soon after the data turn valid."""
        if self._fail_streak & (self._fail_streak - 1) == 0:
            self._make_qp()
        io = self._io
        io["tau_ext"][:] = np.where(np.isfinite(io["tau_ext"]), io["tau_ext"], 0.0)
        self._x0 = estimate.state_vector()
        io["XB"][:] = self._x0[:, None]
        io["AB"][:] = 0.0
        self._have_pred, self._recover, self._rollout_pending = False, False, False
        self.prepare(shift=False)

    def _note_outcome(self, failed: bool) -> None:
        """Count consecutive failed steps; a failed one makes the next step re-initialise first."""
        self._fail_streak = self._fail_streak + 1 if failed else 0
        self._recover = self._recover or failed

    def _exception_step(self, t0: float, exc: Exception) -> ControlStep:
        """The step after an exception inside the solver: hold the command in force (within limits),
        report it, and start afresh (new QP, relinearised at the estimate) on the next step."""
        self._note_outcome(True)
        self._plan, self._have_pred, self._rollout_pending = None, False, False
        held = self._u_prev if self._u_prev is not None else self.limits.p_min_kpa
        u, changed = self.limits.enforce(held, held)
        self._u_prev = u
        return ControlStep(u, None, f"fallback: hold ({type(exc).__name__}: {exc})"[:160], time.perf_counter() - t0,
                           0, True, {"enforce_changed": changed})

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
    def feedback(self, x0: np.ndarray, goal_rad: np.ndarray, *, defer_rollout: bool = False) -> ControlStep:
        """Feedback phase: the command for the measured state x0 (nx,) and goal (na,) [rad] (checked
        against the joint limits) from the prepared QP, then the rollout of its predicted trajectory
        (defer_rollout: left to the next prepare(), which needs it first, so that the command leaves
        sooner; x_pred is then None and the plan is formed there: the commands are the same).
        info: latency_s (x0 in → command out), qp_s, qp_iterations (qpOASES working-set changes),
        enforce_changed, slack_max_rad."""
        if not self._prepared:
            raise NmpcArmError("RealtimeNmpc.feedback() before reset(): no prepared QP")
        x0 = np.asarray(x0, dtype=float).reshape(-1)
        if x0.shape != (self.nx,):
            raise ShapeError("x0", x0.shape, (self.nx,))
        if not np.isfinite(x0).all():
            raise NonFiniteError("x0", x0)
        return self._checked_feedback(x0, check_goal(self.params, goal_rad), defer_rollout)

    def _checked_feedback(self, x0: np.ndarray, goal_rad: np.ndarray, defer_rollout: bool = False) -> ControlStep:
        """feedback() on inputs already checked (x0 (nx,) finite, goal within limits): the steps' own path,
        whose estimate and goal were checked once on entry."""
        t0 = time.perf_counter()
        io = self._io
        io["x0"][:] = x0
        io["goal"][:] = goal_rad
        if self._terminal is not None:
            self._terminal_for(goal_rad)
        self._feedback.eval()
        tq = time.perf_counter()
        self.solve_qp()
        stats = self._qp_stats()
        qp_s = time.perf_counter() - tq
        z = io["z"]
        u_prev = io["u_prev"].copy()      # the command in force when this QP was prepared
        ok = bool(stats.get("success", False)) and bool(np.isfinite(z).all())
        if ok:
            u_raw, status, fallback = u_prev + z[:self.nu], "ok", False
        else:
            reason = stats.get("return_status")
            if self._plan is not None and len(self._plan) > 1:
                self._plan = self._plan[1:]
                u_raw, status = self._plan[0], f"fallback: shifted previous plan (qp: {reason})"
            else:
                self._plan = None
                u_raw, status = u_prev, f"fallback: hold (qp: {reason})"
            fallback = True
        u, changed = self.limits.enforce(u_raw, u_prev)
        latency = time.perf_counter() - t0
        x_pred = None
        if ok and defer_rollout:
            self._rollout_pending = True
        elif ok:
            x_pred = self._complete_rollout()
        self._have_pred = ok
        self._u_prev, self._x0 = u, x0
        info = {"latency_s": latency, "qp_s": qp_s, "qp_iterations": int(stats.get("iter_count", -1)),
                "enforce_changed": changed, "slack_max_rad": float(z[self.nzr:].max()) if ok else float("nan")}
        return ControlStep(u, x_pred, status, time.perf_counter() - t0, 1, fallback, info)

    def _terminal_for(self, goal_rad: np.ndarray) -> None:
        """The terminal cost's P (once per goal: a new goal re-condenses the prepared QP with its P) and
        reference (the equilibrium pressures under the known torques, every step) into the buffers."""
        io = self._io
        if self._terminal_goal is None or not np.array_equal(goal_rad, self._terminal_goal):
            io["P_term"][:] = self._terminal.tail(goal_rad, io["tau_ext"]).P
            self._condense.eval()
            self._terminal_goal = goal_rad.copy()
        io["z_ref"][:] = self._terminal.reference(goal_rad, io["tau_ext"])

    def _complete_rollout(self) -> np.ndarray:
        """The rollout of the last solved QP (predicted states and the plan); returns the states (N+1, nx)."""
        io = self._io
        self._rollout.eval()
        self._plan = io["UP"].T.copy()
        self._rollout_pending = False
        return io["XP"].T.copy()

    def prepare(self, shift: bool = True) -> dict:
        """Preparation phase: linearisation points from the last prediction (shifted by one step, or
        itself with shift=False: a further SQP iteration for the same instant), then the compiled model
        and condensing calls; the command in force is the last one sent. Returns {'model_s',
        'condense_s'} [s]."""
        io = self._io
        if self._rollout_pending:     # feedback(defer_rollout=True) left it here
            self._complete_rollout()
        if self._have_pred:
            if shift and self._shift is not None:   # graded grid: the prediction at t_k + dt_s
                i0, i1, wt = self._shift
                io["XB"][:] = io["XP"][:, i0] * (1.0 - wt) + io["XP"][:, i1] * wt
                io["AB"][:] = io["AP"][:, i0] * (1.0 - wt) + io["AP"][:, i1] * wt
            elif shift:
                io["XB"][:, :-1], io["AB"][:, :-1] = io["XP"][:, 1:], io["AP"][:, 1:]
                io["XB"][:, -1], io["AB"][:, -1] = io["XP"][:, -1], io["AP"][:, -1]
            else:
                io["XB"][:], io["AB"][:] = io["XP"], io["AP"]
        elif self._prepared:   # after a failed QP: hold the last measured state
            io["XB"][:] = self._x0[:, None]
            io["AB"][:] = 0.0
        io["u_prev"][:] = self._u_prev
        t0 = time.perf_counter()
        self._model.eval()
        t1 = time.perf_counter()
        self._condense.eval()
        t2 = time.perf_counter()
        self._prepared = True
        return {"model_s": t1 - t0, "condense_s": t2 - t1}
