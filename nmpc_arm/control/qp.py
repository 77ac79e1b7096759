"""Shared QP plumbing of the decoupled MPCs: condensing a linear model over a horizon, and a set of
small dense QPs of one shape, each kept in its own solver workspace across control steps.

QP form (each of the m problems):  minimise ½ zᵀHz + gᵀz  s.t.  lbx ≤ z ≤ ubx,  lba ≤ A z ≤ uba.

Backends: 'daqp' (default) uses the daqp package's reusable workspace (daqp.Model: set up once per
matrix change, then only vectors are updated; the active set of the previous solve is the starting
point). 'daqp-block' solves the m QPs as one block-diagonal daqp problem: one call per step and no
Python loop over the QPs (the problems are separable, so the solution is the m separate solutions; a
failure of the one solve counts for all m). Any other name is a CasADi conic plugin ('qpoases', 'osqp',
...), kept as a cross-check: CasADi's
Python call overhead (≈ 0.5 ms to convert one 80×41 numpy matrix, ≈ 20 µs per call) makes it several
times slower for these small problems, so its matrices are converted once per change.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import daqp
import numpy as np

from ..errors import ParameterError, ShapeError
from ..quiet import silenced_stdout

_CASADI_OPTIONS: dict[str, dict] = {
    "qpoases": {"printLevel": "none", "sparse": False, "error_on_fail": False},
    "osqp": {"error_on_fail": False, "osqp": {"verbose": False, "eps_abs": 1e-8, "eps_rel": 1e-8,
                                              "polish": True, "max_iter": 50000}},
    "proxqp": {"error_on_fail": False},
    "piqp": {"error_on_fail": False},
    "highs": {"error_on_fail": False},
}
SOLVERS = ("daqp", "daqp-block", *_CASADI_OPTIONS)


def condense(Ad: np.ndarray, Bd: np.ndarray, horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """Prediction matrices of x[k+1] = Ad x[k] + Bd u[k] over `horizon` steps.

    Returns Phi (N·nx, nx) and Gamma (N·nx, N·nu) with [x1; …; xN] = Phi x0 + Gamma [u0; …; u_{N−1}].
    """
    Ad, Bd = np.asarray(Ad, float), np.asarray(Bd, float)
    nx = Ad.shape[0]
    if Ad.shape != (nx, nx) or Bd.ndim != 2 or Bd.shape[0] != nx:
        raise ShapeError("Ad/Bd", (Ad.shape, Bd.shape), "(nx, nx) and (nx, nu)")
    if not (isinstance(horizon, int) and horizon >= 1):
        raise ParameterError("horizon", horizon, "an integer >= 1", "condense")
    nu = Bd.shape[1]
    powers = [np.eye(nx)]
    for _ in range(horizon):
        powers.append(Ad @ powers[-1])
    phi = np.vstack(powers[1:])
    blocks = [p @ Bd for p in powers[:horizon]]  # Ad^i Bd
    gamma = np.zeros((horizon * nx, horizon * nu))
    for k in range(horizon):        # row block: x_{k+1}
        for j in range(k + 1):      # column block: u_j
            gamma[k * nx:(k + 1) * nx, j * nu:(j + 1) * nu] = blocks[k - j]
    return phi, gamma


@dataclass(frozen=True)
class QpBatchResult:
    """Solutions of m QPs: z (m, nz); success (m,) bool; iterations (m,) int; status (m,) text;
    solve_time_s [s] wall time of all m solves together."""

    z: np.ndarray
    success: np.ndarray
    iterations: np.ndarray
    status: tuple[str, ...]
    solve_time_s: float


class DenseQpBatch:
    """m independent dense QPs with nz variables and nc linear constraints each.

    solver: 'daqp', 'daqp-block' (the m QPs as one) or a CasADi conic plugin name (see SOLVERS); options:
    solver settings (daqp settings dict, or casadi.conic options merged over quiet defaults). Each QP keeps
    its own workspace ('daqp-block': the one problem keeps one), so the previous active set carries over;
    `reset()` forgets it (cold start on the next solve).
    Call set_matrices(i, H, A) before the first solve of QP i and whenever its matrices change.
    """

    def __init__(self, m: int, nz: int, nc: int, solver: str = "daqp", options: dict | None = None) -> None:
        if m < 1 or nz < 1 or nc < 0:
            raise ParameterError("m/nz/nc", (m, nz, nc), "m >= 1, nz >= 1, nc >= 0", "DenseQpBatch")
        if solver not in SOLVERS:
            raise ParameterError("solver", solver, f"one of {list(SOLVERS)}", "DenseQpBatch")
        self.m, self.nz, self.nc, self.solver = m, nz, nc, solver
        self._user_options = dict(options or {})
        self._H = np.zeros((m, nz, nz))
        self._A = np.zeros((m, nc, nz))
        self._ready = np.zeros(m, dtype=bool)
        if solver == "daqp":
            self._models = [daqp.Model() for _ in range(m)]
            self._setup_done = np.zeros(m, dtype=bool)
        elif solver == "daqp-block":
            self._block = daqp.Model()
            self._block_H = np.zeros((m * nz, m * nz))
            self._block_A = np.zeros((m * nc, m * nz))
            self._setup_done = np.zeros(1, dtype=bool)
        else:
            opts = {**_CASADI_OPTIONS[solver], **self._user_options}
            sp = {"h": ca.Sparsity.dense(nz, nz), "a": ca.Sparsity.dense(nc, nz)}
            try:
                with silenced_stdout():  # qpOASES prints a banner in every solver object's constructor
                    self._conics = [ca.conic(f"qp_{solver}_{i}", solver, sp, dict(opts)) for i in range(m)]
            except RuntimeError as exc:
                raise ParameterError("options", opts, f"options accepted by conic plugin '{solver}': {exc}",
                                     "DenseQpBatch") from exc
            self._dm: list[tuple[ca.DM, ca.DM] | None] = [None] * m
            self._empty = ca.DM(0, 1)
        self.reset()

    @property
    def last_solution(self) -> np.ndarray:
        """(m, nz) the last solutions (the next solve's warm start; zeros after reset) (a copy)."""
        return self._x0.copy()

    def reset(self) -> None:
        """Forget previous solutions / active sets (the next solve of every QP starts cold)."""
        self._x0 = np.zeros((self.m, self.nz))
        self._lam = np.zeros((self.m, self.nz + self.nc))
        if self.solver in ("daqp", "daqp-block"):
            self._setup_done[:] = False  # a fresh setup clears the working set

    def set_matrices(self, i: int, H: np.ndarray, A: np.ndarray) -> None:
        """New Hessian H (nz, nz) (symmetric positive definite) and constraint matrix A (nc, nz) for QP i."""
        if np.shape(H) != (self.nz, self.nz):
            raise ShapeError("H", np.shape(H), (self.nz, self.nz))
        if np.shape(A) != (self.nc, self.nz):
            raise ShapeError("A", np.shape(A), (self.nc, self.nz))
        self._H[i] = 0.5 * (H + H.T)
        self._A[i] = A
        self._ready[i] = True
        if self.solver == "daqp":
            self._setup_done[i] = False
        elif self.solver == "daqp-block":
            nz, nc = self.nz, self.nc
            self._block_H[i * nz:(i + 1) * nz, i * nz:(i + 1) * nz] = self._H[i]
            self._block_A[i * nc:(i + 1) * nc, i * nz:(i + 1) * nz] = A
            self._setup_done[:] = False
        else:
            self._dm[i] = (ca.DM(self._H[i]), ca.DM(self._A[i]))

    def solve(self, g: np.ndarray, lba: np.ndarray, uba: np.ndarray, lbx: np.ndarray,
              ubx: np.ndarray) -> QpBatchResult:
        """Solve all m QPs. g (m, nz), lba/uba (m, nc), lbx/ubx (m, nz). A QP that fails or returns
        non-finite values has success False (its z row is then NaN)."""
        m, nz, nc = self.m, self.nz, self.nc
        for name, arr, shape in (("g", g, (m, nz)), ("lba", lba, (m, nc)), ("uba", uba, (m, nc)),
                                 ("lbx", lbx, (m, nz)), ("ubx", ubx, (m, nz))):
            if np.shape(arr) != shape:
                raise ShapeError(name, np.shape(arr), shape)
        if not self._ready.all():
            raise ParameterError("matrices", np.flatnonzero(~self._ready).tolist(), "set_matrices() first",
                                 "DenseQpBatch")
        z = np.full((m, nz), np.nan)
        success = np.zeros(m, dtype=bool)
        iters = np.zeros(m, dtype=int)
        status: list[str] = []
        t0 = time.perf_counter()
        if self.solver == "daqp-block":
            self._solve_block(g, lba, uba, lbx, ubx, z, success, iters, status)
        elif self.solver == "daqp":
            lower = np.concatenate([lbx, lba], axis=1)
            upper = np.concatenate([ubx, uba], axis=1)
            g = np.ascontiguousarray(g, dtype=float)
            for i, mod in enumerate(self._models):
                if not self._setup_done[i]:
                    mod.setup(self._H[i], g[i], self._A[i], upper[i], lower[i])
                    if self._user_options:
                        mod.settings = self._user_options
                    self._setup_done[i] = True
                else:
                    mod.update(f=g[i], bupper=upper[i], blower=lower[i])
                x, _, flag, info = mod.solve()
                ok = flag > 0 and x.shape == (nz,) and bool(np.isfinite(x).all())
                if ok:
                    z[i] = x
                    self._lam[i] = info["lam"]
                success[i] = ok
                iters[i] = info["iterations"]
                status.append("ok" if ok else f"daqp exitflag {flag}")
            self._x0[success] = z[success]
        else:
            for i, sol in enumerate(self._conics):
                h_dm, a_dm = self._dm[i]
                out = sol.call([h_dm, g[i], a_dm, lba[i], uba[i], lbx[i], ubx[i], self._x0[i],
                                self._lam[i, :nz], self._lam[i, nz:], self._empty, self._empty])
                xi = np.asarray(out[0]).reshape(-1)
                st = sol.stats()
                ok = bool(st.get("success", False)) and bool(np.all(np.isfinite(xi)))
                if ok:
                    z[i], self._x0[i] = xi, xi
                    self._lam[i, :nz] = np.asarray(out[3]).reshape(-1)
                    self._lam[i, nz:] = np.asarray(out[2]).reshape(-1)
                success[i] = ok
                iters[i] = int(st.get("iter_count", 0) or 0)
                status.append("ok" if ok else str(st.get("return_status", "failed")))
        return QpBatchResult(z, success, iters, tuple(status), time.perf_counter() - t0)

    def _solve_block(self, g, lba, uba, lbx, ubx, z, success, iters, status: list) -> None:
        """The m QPs as one block-diagonal daqp problem (variables, then rows, QP by QP); fills z,
        success, iters (the one solve's iterations, for every QP) and status in place."""
        m, nz = self.m, self.nz
        f = np.ascontiguousarray(g.reshape(-1))
        lower = np.concatenate([lbx.reshape(-1), lba.reshape(-1)])
        upper = np.concatenate([ubx.reshape(-1), uba.reshape(-1)])
        mod = self._block
        if not self._setup_done[0]:
            mod.setup(self._block_H, f, self._block_A, upper, lower)
            if self._user_options:
                mod.settings = self._user_options
            self._setup_done[0] = True
        else:
            mod.update(f=f, bupper=upper, blower=lower)
        x, _, flag, info = mod.solve()
        xs = np.asarray(x, float)
        ok = flag > 0 and xs.shape == (m * nz,) and bool(np.all(np.isfinite(xs)))
        if ok:
            z[:] = xs.reshape(m, nz)
            self._x0[:] = z
            lam = np.asarray(info["lam"], float)
            self._lam[:, :nz] = lam[:m * nz].reshape(m, nz)
            self._lam[:, nz:] = lam[m * nz:].reshape(m, self.nc)
        success[:] = ok
        iters[:] = int(info.get("iterations", 0))
        status.extend(["ok" if ok else f"daqp exitflag {flag}"] * m)
