"""Joint angles of an arm from motion-capture orientations of its DH frames (the paper, section on
King Louie), smoothed into angles and velocities by per-joint Kalman filters.

All joints, the passive shoulder included, are fitted at once: a Levenberg–Marquardt least-squares
fit of q to the measured world orientations R_k of the tracked frames, residual
``log3(R_k,measᵀ · R_k(q))`` (3,) per frame, Jacobian ``Jlog3 · J_k,local`` from Pinocchio's frame
Jacobians, warm-started from the filter's prediction. Only orientations are used (as in the paper),
so any orientation sensor (IMUs) can stand in for the cameras.

Two implementations of that fit (``fit=``): 'lm', the reference (Pinocchio's Python bindings, ≈ 1.9 ms a
sample; the default: the golden runs pin its results bit for bit), and 'compiled' (estimation.mocap_fit:
the same objective, minimiser and stopping tolerance in one generated C function, ≈ 0.05 ms; its angles
equal the reference's to 1e-9 rad, tests/test_mocap_fit.py), which the wall-clock loop uses
(experiments.realtime). A compiled fit that does not converge falls back to the reference.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from ..errors import NonFiniteError, ParameterError, ShapeError
from ..params import ArmParams
from ..signals import DEFAULT_MOCAP_FRAMES, MocapReading, Reading
from .kalman import FilteredJointEstimator, KalmanSettings, Measurement, SampleGates

_RANK_TOL = 1e-6  # singular values below this fraction of the largest count as zero
FIT_METHODS = ("lm", "compiled")


@dataclass(frozen=True)
class OrientationFit:
    """Result of one orientation fit.

    q_rad (n,): fitted angles; observable (n,): joints the used frames determine; residual_rad (m,):
    |log3| per used frame at the solution [rad]; iterations; converged; jacobian (3m, n) at q_rad;
    information_inv (n,): diag((JᵀJ)⁺) when the fit computed it (compiled fit), else None.
    """

    q_rad: np.ndarray
    observable: np.ndarray
    residual_rad: np.ndarray
    iterations: int
    converged: bool
    jacobian: np.ndarray
    information_inv: np.ndarray | None = None


def quat_xyzw_to_matrix(quat_xyzw: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of quaternions (..., 4) given as (x, y, z, w), normalised first."""
    qv = np.asarray(quat_xyzw, dtype=float)
    qv = qv / np.linalg.norm(qv, axis=-1, keepdims=True)
    x, y, z, w = np.moveaxis(qv, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


class MocapEstimator(FilteredJointEstimator):
    """Estimator from MocapReading (link orientations) and PressureReading.

    params: the arm; frames: tracked Pinocchio frame names (DH link frames); orientation_noise_rad:
    std of the measured orientation per axis [rad] (sets the angle measurement variance
    σ²·diag((JᵀJ)⁻¹)); quat_norm_tol: rows whose |‖quat‖ − 1| exceeds this are invalid;
    max_residual_rad: a sample whose best fit leaves a frame further than this from its measurement
    is rejected (a swapped or mislabelled marker); max_iter, tol_rad: fit iteration limit and step
    tolerance [rad]; fit: one of FIT_METHODS (module docstring). kalman, max_outage_s, degraded_after_s,
    pressure_tau_s, gates: see FilteredJointEstimator (a frozen frame counts as a lost marker).
    Raises ParameterError at construction if the frames cannot observe every joint at q = 0.
    """

    sensor_name = "mocap"

    def __init__(self, params: ArmParams, frames: Sequence[str] = DEFAULT_MOCAP_FRAMES, *,
                 orientation_noise_rad: float = math.radians(0.2), kalman: KalmanSettings | None = None,
                 max_outage_s: float = 0.2, degraded_after_s: float = 0.02, pressure_tau_s: float = 0.0,
                 quat_norm_tol: float = 1e-2, max_residual_rad: float = math.radians(10.0),
                 max_iter: int = 50, tol_rad: float = 1e-12, gates: SampleGates | None = None,
                 fit: str = "lm") -> None:
        where = "MocapEstimator"
        self.model = params.model()  # shared, read only
        self.data = self.model.createData()
        self.frames = tuple(frames)
        if not self.frames or len(set(self.frames)) != len(self.frames):
            raise ParameterError("frames", frames, "a non-empty list of distinct frame names", where)
        missing = [f for f in self.frames if not self.model.existFrame(f)]
        if missing:
            names = [fr.name for fr in self.model.frames if fr.name != "universe"]
            raise ParameterError("frames", missing, f"frames of the model: {names}", where)
        self._frame_ids = tuple(self.model.getFrameId(f) for f in self.frames)
        for name, v in (("orientation_noise_rad", orientation_noise_rad), ("quat_norm_tol", quat_norm_tol),
                        ("max_residual_rad", max_residual_rad), ("tol_rad", tol_rad)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0.0):
                raise ParameterError(name, v, "> 0 and finite", where)
        if not (isinstance(max_iter, int) and max_iter >= 1):
            raise ParameterError("max_iter", max_iter, "an integer >= 1", where)
        if fit not in FIT_METHODS:
            raise ParameterError("fit", fit, f"one of {FIT_METHODS}", where)
        self.orientation_noise_rad = float(orientation_noise_rad)
        self.quat_norm_tol, self.max_residual_rad = float(quat_norm_tol), float(max_residual_rad)
        self.max_iter, self.tol_rad, self.fit = max_iter, float(tol_rad), fit
        self._compiled = None
        if fit == "compiled":
            from .mocap_fit import CompiledOrientationFit

            self._compiled = CompiledOrientationFit(self.model, self._frame_ids, _library_name(params.name))
        self._frame_index: dict[tuple[str, ...], np.ndarray] = {}
        super().__init__(params, kalman=kalman, max_outage_s=max_outage_s, degraded_after_s=degraded_after_s,
                         pressure_tau_s=pressure_tau_s, gates=gates)
        observable = self.observable_joints(np.zeros(self.n))
        if not observable.all():
            bad = [params.joint_names[i] for i in np.flatnonzero(~observable)]
            raise ParameterError(
                "frames", self.frames,
                f"a frame set whose orientations observe every joint at q = 0; joints {bad} are unobservable "
                "(e.g. more than three joints, or parallel joints, between two tracked frames)", where,
            )

    # ------------------------------------------------------------------ kinematics
    def frame_rotations(self, q_rad: np.ndarray) -> np.ndarray:
        """World orientations (m, 3, 3) of the tracked frames at q_rad (n,)."""
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q_rad, dtype=float))
        return np.array([self.data.oMf[fid].rotation for fid in self._frame_ids])

    def frame_quaternions(self, q_rad: np.ndarray) -> np.ndarray:
        """World orientations (m, 4) of the tracked frames at q_rad (n,) as quaternions (x, y, z, w)."""
        return np.array([pin.Quaternion(r).coeffs() for r in self.frame_rotations(q_rad)])

    def _local_angular_jacobians(self, q: np.ndarray, rows: np.ndarray) -> tuple[list, np.ndarray]:
        pin.computeJointJacobians(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)
        rots, jacs = [], []
        for k in rows:
            fid = self._frame_ids[k]
            rots.append(self.data.oMf[fid].rotation.copy())
            jacs.append(pin.getFrameJacobian(self.model, self.data, fid, pin.ReferenceFrame.LOCAL)[3:6])
        return rots, np.array(jacs).reshape(-1, self.n)

    def orientation_jacobian(self, q_rad: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
        """(3m, n): local angular velocity of each tracked frame (rows: which) per unit joint rate."""
        rows = np.arange(len(self.frames)) if rows is None else np.asarray(rows)
        return self._local_angular_jacobians(np.asarray(q_rad, dtype=float), rows)[1]

    def observable_joints(self, q_rad: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
        """(n,) bool: joints whose angle the tracked orientations (rows: which) determine at q_rad."""
        return _observable(self.orientation_jacobian(q_rad, rows))

    # ------------------------------------------------------------------ the fit
    def fit_angles(self, quat_xyzw: np.ndarray, q0_rad: np.ndarray,
                   valid: np.ndarray | None = None) -> OrientationFit:
        """Fit all joint angles to measured orientations (m, 4) (x, y, z, w) of self.frames.

        q0_rad (n,): warm start (the fit converges to the solution nearest to it); valid (m,): rows to
        use (default all). Each angle is returned as the 2π-equivalent nearest to q0. Unobservable
        joints stay at q0 (the damped steps have no component along the Jacobian's null space).
        """
        quat = np.asarray(quat_xyzw, dtype=float)
        if quat.shape != (len(self.frames), 4):
            raise ShapeError("quat_xyzw", quat.shape, (len(self.frames), 4))
        rows = np.arange(len(self.frames)) if valid is None else np.flatnonzero(np.asarray(valid, dtype=bool))
        if rows.size == 0:
            raise ParameterError("valid", valid, "at least one valid row", "MocapEstimator.fit_angles")
        if not np.isfinite(quat[rows]).all():
            raise NonFiniteError("quat_xyzw", quat[rows])
        q = np.array(q0_rad, dtype=float).reshape(-1)
        if q.shape != (self.n,):
            raise ShapeError("q0_rad", q.shape, (self.n,))
        if self._compiled is not None:
            done = self._compiled.fit(quat, rows, q, self.max_iter, self.tol_rad)
            if done is not None:
                q_fit, r, jac, iterations = done
                observable, information_inv = _information(jac)
                return OrientationFit(q_rad=_nearest(q_fit, q), observable=observable,
                                      residual_rad=np.linalg.norm(r.reshape(-1, 3), axis=1), iterations=iterations,
                                      converged=True, jacobian=jac, information_inv=information_inv)
        r_meas = quat_xyzw_to_matrix(quat[rows])

        def residual(qq):
            rots, jac_local = self._local_angular_jacobians(qq, rows)
            res, jac = [], []
            for j, (rm, rq) in enumerate(zip(r_meas, rots, strict=True)):
                rel = rm.T @ rq
                res.append(pin.log3(rel))
                jac.append(pin.Jlog3(rel) @ jac_local[3 * j:3 * j + 3])
            return np.concatenate(res), np.vstack(jac)

        r, jac = residual(q)
        cost = float(r @ r)
        mu, converged, iterations = 1e-9, False, 0
        for iterations in range(1, self.max_iter + 1):  # noqa: B007 (reported after the loop)
            hess, grad = jac.T @ jac, jac.T @ r
            damp = mu * max(float(np.max(np.diag(hess))), 1e-12)
            step = -np.linalg.solve(hess + damp * np.eye(self.n), grad)
            q_new = q + step
            r_new, jac_new = residual(q_new)
            cost_new = float(r_new @ r_new)
            if cost_new <= cost:
                q, r, jac, cost = q_new, r_new, jac_new, cost_new
                mu = max(mu / 10.0, 1e-12)
                if np.max(np.abs(step)) < self.tol_rad or cost < 1e-30:
                    converged = True
                    break
            else:
                mu *= 10.0
                if mu > 1e8:
                    break
        q = _nearest(q, np.asarray(q0_rad, dtype=float).reshape(-1))
        res_norm = np.linalg.norm(r.reshape(-1, 3), axis=1)
        return OrientationFit(q_rad=q, observable=_observable(jac), residual_rad=res_norm,
                              iterations=iterations, converged=converged, jacobian=jac)

    # ------------------------------------------------------------------ estimator hooks
    def _is_joint_reading(self, reading: Reading) -> bool:
        return isinstance(reading, MocapReading)

    def _rows(self, reading: MocapReading) -> np.ndarray:
        m = len(reading.frames)
        quat = np.asarray(reading.quat_xyzw, dtype=float)
        valid = np.asarray(reading.valid, dtype=bool).reshape(-1)
        if quat.shape != (m, 4) or valid.shape != (m,):
            raise ShapeError("MocapReading.quat_xyzw / valid", (quat.shape, valid.shape), ((m, 4), (m,)))
        return quat

    def _measure(self, reading: MocapReading, x_prior: np.ndarray, frozen: np.ndarray,
                 at_rest: bool) -> Measurement | str:
        quat = self._rows(reading)
        valid = np.asarray(reading.valid, dtype=bool).reshape(-1)
        index = self._index(tuple(reading.frames))       # (m,) row of each reading frame, −1: not tracked
        with np.errstate(invalid="ignore"):
            use = ((index >= 0) & valid & ~frozen & np.isfinite(quat).all(axis=1)
                   & (np.abs(np.linalg.norm(quat, axis=1) - 1.0) <= self.quat_norm_tol))
        rows = np.zeros((len(self.frames), 4))
        ok = np.zeros(len(self.frames), dtype=bool)
        rows[index[use]], ok[index[use]] = quat[use], True
        if not ok.any():
            return "frozen" if frozen.any() else "invalid"
        fit = self.fit_angles(rows, x_prior[:, 0], ok)
        if not np.isfinite(fit.q_rad).all() or float(fit.residual_rad.max()) > self.max_residual_rad:
            return "invalid"
        if fit.information_inv is not None:
            info_inv = fit.information_inv
        else:
            jac = fit.jacobian
            info_inv = np.diag(np.linalg.pinv(jac.T @ jac, rcond=_RANK_TOL**2))
        r_rad2 = self.orientation_noise_rad**2 * np.clip(info_inv, 1e-300, None)
        return Measurement(z_rad=fit.q_rad, r_rad2=r_rad2, mask=fit.observable, complete=bool(ok.all()),
                           incomplete="frozen" if frozen.any() else "partial")


    def _index(self, names: tuple[str, ...]) -> np.ndarray:
        """(len(names),) row of each name in self.frames, −1 for a frame not tracked (cached per tuple)."""
        index = self._frame_index.get(names)
        if index is None:
            row = {f: k for k, f in enumerate(self.frames)}
            index = self._frame_index[names] = np.array([row.get(f, -1) for f in names], dtype=int)
        return index


def _nearest(q: np.ndarray, q0: np.ndarray) -> np.ndarray:
    """Each angle of q (n,) as its 2π-equivalent nearest to q0 (n,)."""
    return q0 + np.mod(q - q0 + math.pi, 2.0 * math.pi) - math.pi


def _library_name(params_name: str) -> str:
    """The compiled fit's library name for an arm (a C identifier)."""
    return "mocap_gn_" + "".join(c if c.isalnum() else "_" for c in params_name)


def _information(jac: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(observable (n,) bool, diag((JᵀJ)⁺) (n,)) of jac (3m, n) from one eigendecomposition of JᵀJ, with
    the rank rule of _observable and of np.linalg.pinv(JᵀJ, rcond=_RANK_TOL²): eigenvalues above
    _RANK_TOL²·the largest (singular values of J above _RANK_TOL·the largest)."""
    n = jac.shape[1]
    lam, vec = np.linalg.eigh(jac.T @ jac)          # ascending
    if lam[-1] <= 0.0:
        return np.zeros(n, dtype=bool), np.zeros(n)
    kept = lam > _RANK_TOL**2 * lam[-1]
    if np.count_nonzero(kept) == n:                 # full rank (every frame seen): no selections needed
        return np.ones(n, dtype=bool), (vec ** 2) @ (1.0 / lam)
    null = vec[:, ~kept]
    observable = np.linalg.norm(null, axis=1) < 1e-6 if null.size else np.ones(n, dtype=bool)
    return observable, (vec[:, kept] ** 2) @ (1.0 / lam[kept])


def _observable(jac: np.ndarray) -> np.ndarray:
    """(n,) bool: unit joint directions inside the row space of jac (3m, n)."""
    n = jac.shape[1]
    _, s, vt = np.linalg.svd(jac, full_matrices=True)
    if s.size == 0 or s[0] == 0.0:
        return np.zeros(n, dtype=bool)
    rank = int(np.sum(s > _RANK_TOL * s[0]))
    null = vt[rank:]                      # (n - rank, n) basis of the null space
    return np.linalg.norm(null, axis=0) < 1e-6 if null.size else np.ones(n, dtype=bool)


__all__ = ["FIT_METHODS", "MocapEstimator", "OrientationFit", "quat_xyzw_to_matrix"]
