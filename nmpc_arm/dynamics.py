"""Dynamics: the paper's decoupled per-joint linear model, and (CasADi) the coupled whole arm."""

from __future__ import annotations

import functools

import casadi as ca
import numpy as np

from .integrate import rk4
from .kinematics import with_payload
from .params import JointParams
from .pneumatics import pressure_model_matrices


def joint_linear_model(
    joint: JointParams, inertia_kgm2: float, q_lin_rad: float = 0.0, k_extra_nm_per_rad: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """The paper's four-state decoupled joint model (eq. 2, 3–6) in continuous time.

    State [q̇, q, P0, P1] [rad/s, rad, kPa, kPa], input [Pd0, Pd1] [kPa]:
        I·q̈ = gamma0·P0 − gamma1·P1 − (k_s(q_lin) + k_extra)·q − k_d·q̇,   Ṗ = −alpha·P + beta·Pd.
    The stiffness is the secant k_s(q_lin) = k0 + k2·q_lin², held constant over the horizon as in the
    paper; k_extra [N·m/rad] adds e.g. a linearised gravity stiffness. Returns A (4, 4), B (4, 2).
    """
    inertia = float(inertia_kgm2)
    if not inertia > 0:
        from .errors import ParameterError

        raise ParameterError("inertia_kgm2", inertia_kgm2, "> 0", f"joint '{joint.name}'")
    k = float(joint.stiffness_nm_per_rad(q_lin_rad)) + k_extra_nm_per_rad
    A = np.array([
        [-joint.kd_nms_per_rad / inertia, -k / inertia,
         joint.gamma0_nm_per_kpa / inertia, -joint.gamma1_nm_per_kpa / inertia],
        [1.0, 0.0, 0.0, 0.0],
        [0.0, 0.0, 0.0, 0.0],
        [0.0, 0.0, 0.0, 0.0],
    ])
    B = np.zeros((4, 2))
    A[2:, 2:], B[2:, :] = pressure_model_matrices(joint)
    return A, B


# =========================================================================== coupled whole-arm dynamics
# Spatial algebra follows Pinocchio: motions (linear, angular), forces (force, torque), all in local
# joint frames; liMi = jointPlacement · R_joint(q). Expressions are CasADi SX built from the model data
# (the PyPI `pin` wheel has no pinocchio.casadi).


_ZERO_TOL = 1e-14
_AXES = {"JointModelRX": (1.0, 0.0, 0.0), "JointModelRY": (0.0, 1.0, 0.0), "JointModelRZ": (0.0, 0.0, 1.0)}


def _clean(a, tol: float = _ZERO_TOL) -> np.ndarray:
    """Round entries below tol (cos(pi/2) ~ 6e-17) to exact zeros: SX then drops the products."""
    a = np.array(a, dtype=float)
    a[np.abs(a) < tol] = 0.0
    return a


def _joint_axes(model) -> list[np.ndarray]:
    """Unit rotation axis (3,) of every joint (1..njoints-1); rejects non-revolute joints."""
    from .errors import ParameterError

    axes = []
    for i in range(1, model.njoints):
        jm = model.joints[i]
        kind = jm.shortname()
        if kind in _AXES:
            axes.append(np.array(_AXES[kind]))
        elif kind == "JointModelRevoluteUnaligned":
            ax = np.asarray(jm.extract().axis, dtype=float)
            axes.append(_clean(ax / np.linalg.norm(ax)))
        else:
            raise ParameterError(
                f"joint '{model.names[i]}' type", kind,
                "JointModelRX/RY/RZ or JointModelRevoluteUnaligned (1-DoF revolute, nq = nv = 1)",
                "casadi dynamics",
            )
        if jm.nq != 1 or jm.nv != 1:
            raise ParameterError(f"joint '{model.names[i]}' nq/nv", (jm.nq, jm.nv), "1, 1", "casadi dynamics")
    return axes


def _rotation(axis: np.ndarray, q):
    """R (3×3 SX) of a rotation by q about a unit axis; exact sparse forms for x, y, z."""
    c, s = ca.cos(q), ca.sin(q)
    x, y, z = (float(a) for a in axis)
    if (x, y, z) == (1.0, 0.0, 0.0):
        return ca.vertcat(ca.horzcat(1, 0, 0), ca.horzcat(0, c, -s), ca.horzcat(0, s, c))
    if (x, y, z) == (0.0, 1.0, 0.0):
        return ca.vertcat(ca.horzcat(c, 0, s), ca.horzcat(0, 1, 0), ca.horzcat(-s, 0, c))
    if (x, y, z) == (0.0, 0.0, 1.0):
        return ca.vertcat(ca.horzcat(c, -s, 0), ca.horzcat(s, c, 0), ca.horzcat(0, 0, 1))
    K = ca.DM(_clean([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]]))
    return ca.DM.eye(3) + s * K + (1 - c) * ca.DM(_clean(np.asarray(K) @ np.asarray(K)))


class _Chain:
    """Per-joint constant data of a revolute chain, read once from a pinocchio.Model."""

    def __init__(self, model) -> None:
        self.n = model.nv
        self.axes = _joint_axes(model)
        self.parents = [int(model.parents[i]) - 1 for i in range(1, model.njoints)]  # -1: universe
        self.idx_v = [int(model.idx_vs[i]) for i in range(1, model.njoints)]
        self.R0 = [_clean(model.jointPlacements[i].rotation) for i in range(1, model.njoints)]
        self.p0 = [_clean(model.jointPlacements[i].translation) for i in range(1, model.njoints)]
        self.mass = [float(model.inertias[i].mass) for i in range(1, model.njoints)]
        self.com = [_clean(model.inertias[i].lever) for i in range(1, model.njoints)]
        self.Ic = [_clean(model.inertias[i].inertia) for i in range(1, model.njoints)]
        self.armature = _clean(np.asarray(model.armature, dtype=float).reshape(-1))
        self.gravity = _clean(model.gravity.linear)

    def placement(self, i: int, qi):
        """(R, p) of liMi: joint i's frame in its parent's frame at angle qi."""
        return ca.mtimes(ca.DM(self.R0[i]), _rotation(self.axes[i], qi)), ca.DM(self.p0[i])

    def motion_to_child(self, R, p, lin, ang):
        """liMi⁻¹ acting on a parent motion (lin, ang)."""
        return ca.mtimes(R.T, lin - ca.cross(p, ang)), ca.mtimes(R.T, ang)

    def force_to_parent(self, R, p, f, n):
        """liMi acting on a child force (f, n)."""
        fp = ca.mtimes(R, f)
        return fp, ca.mtimes(R, n) + ca.cross(p, fp)

    def inertia_times(self, i: int, lin, ang):
        """Spatial inertia of body i times a motion: (m·(v − c×w), I_c·w + c×f)."""
        c = ca.DM(self.com[i])
        f = self.mass[i] * (lin - ca.cross(c, ang))
        return f, ca.mtimes(ca.DM(self.Ic[i]), ang) + ca.cross(c, f)

    def inertia_matrix(self, i: int) -> np.ndarray:
        """6×6 spatial inertia of body i (linear first)."""
        m, c, Ic = self.mass[i], self.com[i], self.Ic[i]
        cx = _skew(c)
        out = np.zeros((6, 6))
        out[:3, :3] = m * np.eye(3)
        out[:3, 3:] = -m * cx
        out[3:, :3] = m * cx
        out[3:, 3:] = Ic - m * cx @ cx
        return _clean(out)


def casadi_frame_rotations(model, frame_ids, q) -> list:
    """World rotations (3×3 SX) of the frames frame_ids at the SX angles q (nv,): pinocchio's
    data.oMf[id].rotation after framesForwardKinematics, for a chain/tree of 1-DoF revolute joints."""
    ch = _Chain(model)
    joint = [None] * ch.n
    for i in range(ch.n):
        R, _ = ch.placement(i, q[ch.idx_v[i]])
        joint[i] = R if ch.parents[i] < 0 else ca.mtimes(joint[ch.parents[i]], R)
    out = []
    for fid in frame_ids:
        frame = model.frames[int(fid)]
        rf = ca.DM(_clean(frame.placement.rotation))
        out.append(rf if frame.parentJoint == 0 else ca.mtimes(joint[frame.parentJoint - 1], rf))
    return out


def _skew(v) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _sx_skew(v):
    return ca.vertcat(ca.horzcat(0, -v[2], v[1]), ca.horzcat(v[2], 0, -v[0]), ca.horzcat(-v[1], v[0], 0))


def _motion_matrix_to_child(R, p):
    """6×6 matrix X of liMi⁻¹ on motions (linear first): v_child = X·v_parent."""
    Rt = R.T
    return ca.vertcat(ca.horzcat(Rt, -ca.mtimes(Rt, _sx_skew(p))), ca.horzcat(ca.SX(3, 3), Rt))


def casadi_rnea(model, name: str = "rnea") -> ca.Function:
    """Recursive Newton–Euler inverse dynamics as a CasADi SX Function (q, v, a) -> tau, each (nv,),
    matching pinocchio.rnea (gravity, armature) for a chain/tree of 1-DoF revolute joints."""
    return _chain_function(model, name, _rnea_expr, ("q", "v", "a"), "tau")


def _rnea_expr(ch: _Chain, q, v, a):
    n = ch.n
    zero = ca.SX.zeros(3, 1)
    g = ca.DM(-ch.gravity)  # a0 = −gravity
    vel, acc, frc, plc = [None] * n, [None] * n, [None] * n, [None] * n
    for i in range(n):
        k = ch.idx_v[i]
        R, p = ch.placement(i, q[k])
        plc[i] = (R, p)
        S = ca.DM(ch.axes[i])
        if ch.parents[i] < 0:
            vl, va = zero, zero
            al, aa = ch.motion_to_child(R, p, g, ca.DM.zeros(3, 1))
        else:
            vl, va = ch.motion_to_child(R, p, *vel[ch.parents[i]])
            al, aa = ch.motion_to_child(R, p, *acc[ch.parents[i]])
        va = va + S * v[k]
        # a_i = X a_parent + S·a + v_i × (S·v)
        al = al + ca.cross(vl, S * v[k])
        aa = aa + S * a[k] + ca.cross(va, S * v[k])
        vel[i], acc[i] = (vl, va), (al, aa)
        fl, fa = ch.inertia_times(i, al, aa)
        hl, ha = ch.inertia_times(i, vl, va)
        # f_i = I a + v ×* (I v):  (w×h_l, w×h_a + v×h_l)
        frc[i] = [fl + ca.cross(va, hl), fa + ca.cross(va, ha) + ca.cross(vl, hl)]
    tau = [None] * n
    for i in reversed(range(n)):
        k = ch.idx_v[i]
        tau[k] = ca.dot(ca.DM(ch.axes[i]), frc[i][1]) + ch.armature[k] * a[k]
        par = ch.parents[i]
        if par >= 0:
            fl, fa = ch.force_to_parent(*plc[i], *frc[i])
            frc[par][0] = frc[par][0] + fl
            frc[par][1] = frc[par][1] + fa
    return ca.vertcat(*tau)


def casadi_aba(model, name: str = "aba", symmetric: bool = False) -> ca.Function:
    """Articulated-body forward dynamics as a CasADi SX Function (q, v, tau) -> qdd, each (nv,),
    matching pinocchio.aba (gravity, armature) for a chain/tree of 1-DoF revolute joints.

    symmetric: build each articulated inertia's upper triangle only and carry it to the parent by
    3×3 blocks (rotation, then the shift by the joint offset) instead of a dense 6×6 X^T·I·X: ≈ 25 %
    fewer operations, the same q̈ up to rounding (not the same bits as symmetric=False)."""
    expr = functools.partial(_aba_expr, symmetric=symmetric)
    return _chain_function(model, name, expr, ("q", "v", "tau"), "qdd")


def _chain_function(model, name: str, expr, inputs: tuple[str, ...], output: str) -> ca.Function:
    """CasADi SX Function `name`: inputs (each (nv,) symbols, named) -> output = expr(_Chain(model), *inputs)."""
    ch = _Chain(model)
    syms = [ca.SX.sym(s, ch.n) for s in inputs]
    return ca.Function(name, syms, [expr(ch, *syms)], list(inputs), [output])


def _aba_expr(ch: _Chain, q, v, tau, symmetric: bool = False):
    """q̈ of the ABA; symmetric: symmetric articulated inertias carried to the parent by 3×3 blocks and
    the joint transforms applied as (R, p) instead of 6×6 matrices (casadi_aba's option)."""
    n = ch.n
    X, Rp, Sv, c, vel, IA, pA = [None] * n, [None] * n, [None] * n, [None] * n, [None] * n, [None] * n, [None] * n

    def to_child(i, m):  # liMi⁻¹ on a parent motion m (6,)
        return ca.vertcat(*ch.motion_to_child(*Rp[i], m[:3], m[3:])) if symmetric else ca.mtimes(X[i], m)

    for i in range(n):
        k = ch.idx_v[i]
        R, p = ch.placement(i, q[k])
        Rp[i] = (R, p)
        X[i] = None if symmetric else _motion_matrix_to_child(R, p)
        Sv[i] = ca.DM(np.concatenate([np.zeros(3), ch.axes[i]]))
        vj = Sv[i] * v[k]
        vi = vj if ch.parents[i] < 0 else to_child(i, vel[ch.parents[i]]) + vj
        vel[i] = vi
        vl, va = vi[:3], vi[3:]
        # c = v × vj (motion cross product), vj purely angular
        c[i] = ca.vertcat(ca.cross(vl, vj[3:]), ca.cross(va, vj[3:]))
        IA[i] = ca.SX(ca.DM(ch.inertia_matrix(i)))
        hl, ha = ch.inertia_times(i, vl, va)
        pA[i] = ca.vertcat(ca.cross(va, hl), ca.cross(va, ha) + ca.cross(vl, hl))
    U, D, u = [None] * n, [None] * n, [None] * n
    for i in reversed(range(n)):
        k = ch.idx_v[i]
        U[i] = IA[i][:, 3:] @ ca.DM(ch.axes[i])
        D[i] = ca.dot(ca.DM(ch.axes[i]), U[i][3:]) + ch.armature[k]
        u[i] = tau[k] - ca.dot(ca.DM(ch.axes[i]), pA[i][3:])
        par = ch.parents[i]
        if par >= 0 and symmetric:
            ud = U[i] / D[i]
            Ia = ca.SX(6, 6)
            for r in range(6):
                for s_ in range(r, 6):
                    Ia[r, s_] = IA[i][r, s_] - ud[r] * U[i][s_]
                    Ia[s_, r] = Ia[r, s_]
            pa = pA[i] + ca.mtimes(Ia, c[i]) + ud * u[i]
            IA[par] = IA[par] + _inertia_to_parent(*Rp[i], Ia)
            pA[par] = pA[par] + ca.vertcat(*ch.force_to_parent(*Rp[i], pa[:3], pa[3:]))
        elif par >= 0:
            Ia = IA[i] - ca.mtimes(U[i], U[i].T) / D[i]
            pa = pA[i] + ca.mtimes(Ia, c[i]) + U[i] * (u[i] / D[i])
            IA[par] = IA[par] + ca.mtimes([X[i].T, Ia, X[i]])
            pA[par] = pA[par] + ca.mtimes(X[i].T, pa)
    qdd, acc = [None] * n, [None] * n
    a0 = ca.DM(np.concatenate([-ch.gravity, np.zeros(3)]))
    for i in range(n):
        k = ch.idx_v[i]
        ap = a0 if ch.parents[i] < 0 else acc[ch.parents[i]]
        ai = to_child(i, ap) + c[i]
        qdd[k] = (u[i] - ca.dot(U[i], ai)) / D[i]
        acc[i] = ai + Sv[i] * qdd[k]
    return ca.vertcat(*qdd)


def _sym3(m):
    """3×3 SX from the upper triangle of m (a 3×3 SX), mirrored."""
    return ca.vertcat(ca.horzcat(m[0, 0], m[0, 1], m[0, 2]), ca.horzcat(m[0, 1], m[1, 1], m[1, 2]),
                      ca.horzcat(m[0, 2], m[1, 2], m[2, 2]))


def _rotate_sym(R, a):
    """R·a·Rᵀ (3×3) for a symmetric a: the upper triangle computed, mirrored."""
    w = ca.mtimes(R, a)
    out = ca.SX(3, 3)
    for i in range(3):
        for j in range(i, 3):
            out[i, j] = ca.dot(w[i, :].T, R[j, :].T)
    return _sym3(out)


def _inertia_to_parent(R, p, ia):
    """Xᵀ·ia·X (6×6, linear first) for X = liMi⁻¹ on motions and a symmetric ia = [[A, B], [Bᵀ, C]]:
    A1, B1, C1 = R·(A, B, C)·Rᵀ, then the shift by p (P = p×):
    [[A1, B1 − A1·P], [(B1 − A1·P)ᵀ, C1 + P·B1 + (P·B1)ᵀ + P·A1·Pᵀ]]."""
    A, B, C = ia[:3, :3], ia[:3, 3:], ia[3:, 3:]
    a1, c1 = _rotate_sym(R, A), _rotate_sym(R, C)
    b1 = ca.mtimes([R, B, R.T])
    P = _sx_skew(p)
    tr = b1 - ca.mtimes(a1, P)
    pb = ca.mtimes(P, b1)
    pa = ca.mtimes(P, a1)
    br = ca.SX(3, 3)
    for i in range(3):
        for j in range(i, 3):
            br[i, j] = c1[i, j] + pb[i, j] + pb[j, i] + ca.dot(pa[i, :].T, P[j, :].T)
    return ca.vertcat(ca.horzcat(a1, tr), ca.horzcat(tr.T, _sym3(br)))


class ArmDynamics:
    """Whole-arm dynamics x = [q, v, p], u = pd (layout of nmpc_arm.pneumatics) as CasADi Functions.

    M(q)·q̈ + C(q, q̇)·q̇ + g(q) = tau_pneu(q, q̇, p) (rigid bodies from the pinocchio model, the
    pneumatic joint torques from ArmPneumatics), ṗ = −alpha·p + beta·pd.

    f: (x, u) -> xdot (nx,), explicit form through ABA.
    f_implicit: (x, a, u) -> rnea(q, v, a) − tau_pneu(q, v, p) (n,), zero on the dynamics; the
    inverse-dynamics form used by the NMPC transcription (no symbolic mass-matrix inverse).
    f_implicit_with(): the same residual with the torque-law parameters an input, (x, a, theta) -> (n,)
    (theta: ArmPneumatics.torque_parameters layout; the RTI's runtime model parameters).
    payload_kg [kg]: a point mass at the 'ee' frame, part of the model.
    """

    def __init__(self, params, payload_kg: float = 0.0) -> None:
        from .pneumatics import ArmPneumatics

        self.params = params
        self.payload_kg = float(payload_kg)
        shared = params.model()
        self.model = shared if self.payload_kg == 0.0 else with_payload(shared, self.payload_kg)
        self.pneumatics = pn = ArmPneumatics(params)
        self.n, self.na, self.nx, self.nu = pn.n, pn.na, pn.nx, pn.nu
        self.rnea = casadi_rnea(self.model)
        self.aba = casadi_aba(self.model)
        x, u, a = ca.SX.sym("x", self.nx), ca.SX.sym("u", self.nu), ca.SX.sym("a", self.n)
        q, v, p = pn.split(x)
        tau = pn.torque(q, v, p)
        xdot = ca.vertcat(v, self.aba(q, v, tau), pn.pressure_rate(p, u))
        self.f = ca.Function("f", [x, u], [xdot], ["x", "u"], ["xdot"])
        self.f_implicit = ca.Function(
            "f_implicit", [x, a, u], [self.rnea(q, v, a) - tau], ["x", "a", "u"], ["res"])
        self._jac = ca.Function(
            "f_jac", [x, u], [ca.jacobian(xdot, x), ca.jacobian(xdot, u)], ["x", "u"], ["A", "B"])
        qs = ca.SX.sym("q", self.n)
        self._gravity = ca.Function("g", [qs], [self.rnea(qs, ca.DM.zeros(self.n), ca.DM.zeros(self.n))])

    def f_implicit_with(self) -> ca.Function:
        """(x, a, theta) -> rnea(q, v, a) − tau_pneu(q, v, p; theta) (n,): f_implicit with the bladder gains
        and stiffness theta (pneumatics.ArmPneumatics.torque_with) instead of the parameters' own."""
        pn = self.pneumatics
        x, a, th = ca.SX.sym("x", self.nx), ca.SX.sym("a", self.n), ca.SX.sym("theta", pn.n_torque_parameters)
        q, v, p = pn.split(x)
        return ca.Function("f_implicit_with", [x, a, th], [self.rnea(q, v, a) - pn.torque_with(q, v, p, th)],
                           ["x", "a", "theta"], ["res"])

    # ------------------------------------------------------------------ numeric helpers
    def xdot(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """State derivative (nx,) at x (nx,), u (nu,)."""
        return np.asarray(self.f(x, u), dtype=float).reshape(-1)

    def linearize(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Jacobians A = ∂f/∂x (nx, nx), B = ∂f/∂u (nx, nu) at (x, u)."""
        A, B = self._jac(x, u)
        return np.asarray(A, dtype=float), np.asarray(B, dtype=float)

    def gravity_torque(self, q: np.ndarray) -> np.ndarray:
        """g(q) [N·m] (n,): the torque the joints must supply to hold q against gravity."""
        return np.asarray(self._gravity(q), dtype=float).reshape(-1)

    def static_pressures(self, q: np.ndarray, p_mean_kpa: float = 50.0) -> np.ndarray:
        """Bladder pressures (nu,) [kPa] that hold the actuated joints at q (n,) against stiffness and
        gravity (the passive joint is not held). Not clipped to limits."""
        return self.pneumatics.static_pressures(q, self.gravity_torque(q), p_mean_kpa)

    def rk4_step(self, dt_s: float, substeps: int = 1) -> ca.Function:
        """(x, u) -> x after dt_s [s] with `substeps` RK4 steps of the explicit model (u held)."""
        x, u = ca.SX.sym("x", self.nx), ca.SX.sym("u", self.nu)
        xk = rk4(self.f, x, dt_s, u, substeps=substeps)
        return ca.Function("rk4", [x, u], [xk], ["x", "u"], ["x_next"])

    def eigen_rates(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """|λ| [1/s] of the linearisation's eigenvalues at (x, u), sorted descending (stiffness check:
        a fixed-step integrator needs |λ|·dt inside its stability region)."""
        return np.sort(np.abs(np.linalg.eigvals(self.linearize(x, u)[0])))[::-1]
