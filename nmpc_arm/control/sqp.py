"""Converged coupled NMPC: a Gauss–Newton SQP on the real-time iteration's structure, iterated to a
tolerance within the control period (anytime).

Each iteration is one RealtimeNmpc iteration (control/rti.py): linearise the inverse-dynamics residual
along the current iterate, condense (compiled C), solve the dense QP with qpOASES hot-started from the
previous active set, roll the linearised model out. The first iteration of a step starts from the
previous step's solution shifted by one period (prepared right after the previous command); the next
ones re-linearise at the last iterate for the same instant (same measured state, same command in force).
The problem is RealtimeNmpc's: with ``blocks=None`` (no move blocking) it is CoupledNmpc's
transcription, up to the slacks (one per joint and side over the horizon instead of one per node; the
same solution while the plan keeps to the joint limits).

Convergence (SqpSettings): the QP is solved exactly at each iteration (its stationarity and
complementarity hold), so the NLP's KKT residual at an iterate is its primal infeasibility — the
residual rnea − τ_pneu ≠ 0 at the linearisation point, measured as the acceleration defect
d = M⁻¹·res (rad/s²; the trapezoid and pressure-hold constraints are linear and hold exactly along a
rollout) — plus the Gauss–Newton step, measured on the planned commands. An iterate counts as converged
when the step from the previous iterate is ≤ tol_kpa on every planned command and the defect at the
point the step was linearised at is ≤ tol_defect_rad_s2. Anytime: a further iteration starts only if it,
and the next step's preparation, are expected to end within time_budget_s of the start of the step
(the longest iteration and the last preparation of this step are the estimates); the command is the last
iterate's, always through CommandLimits.enforce. ControlStep.iterations and info report what was reached.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from ..params import ArmParams
from ..signals import ControlStep, StateEstimate
from .base import check_estimate, check_goal
from .rti import RealtimeNmpc
from .settings import MpcSettings, RtiSettings, SqpSettings
from .weights import MpcWeights


def _sqp_settings(settings: MpcSettings | None) -> SqpSettings:
    """SqpSettings from None, an SqpSettings, an RtiSettings (its fields, the SQP defaults for the rest)
    or the common MpcSettings."""
    if type(settings) is RtiSettings:
        return SqpSettings(**{f.name: getattr(settings, f.name) for f in dataclasses.fields(RtiSettings)})
    return SqpSettings.coerce(settings)


class SqpNmpc(RealtimeNmpc):
    """Whole-arm NMPC by SQP iterated to a tolerance each step (Controller protocol, AcceptsDisturbance);
    see the module docstring. settings: SqpSettings (or RtiSettings / MpcSettings, SQP defaults for the
    rest).

    ControlStep.iterations: the SQP iterations of the step. info: sqp_iterations, sqp_converged (bool),
    sqp_stop ('converged', 'time', 'max_iterations', 'qp_failed': a later iteration's QP failed and the
    previous iterate was kept), sqp_step_kpa (last step on the planned commands), sqp_defect_rad_s2
    (acceleration defect at the last linearisation point), qp_iterations (qpOASES working-set changes,
    summed), latency_s (step start → final command), qp_s, model_s, condense_s (summed over the step),
    (the preparations include the one for the next step, prepare_s), overhead_s (the rest), enforce_changed,
    slack_max_rad.
    """

    name = "nmpc-sqp"

    def __init__(self, params: ArmParams, weights: MpcWeights | None = None,
                 settings: MpcSettings | None = None) -> None:
        super().__init__(params, weights, _sqp_settings(settings))
        self._last_prepare_s = 0.0
        # on a graded grid, the stage whose command is in force dt_s after stage k starts
        t = self.grid.node_times_s[:-1] + self.dt_s
        self._plan_shift = None if self.grid.uniform else \
            np.minimum([self.grid.stage_at(tk) for tk in t], self.N - 1)

    # ------------------------------------------------------------------ convergence measures
    def _defect(self) -> float:
        """‖d‖∞ [rad/s²] at the prepared linearisation point (XB, AB): d = AB − (AL + K·XB) = M⁻¹·res."""
        io, n, nx, N = self._io, self.n, self.nx, self.N
        K3 = io["K"].reshape(n, nx, N + 1, order="F")
        d = io["AB"] - io["AL"] - np.einsum("ijk,jk->ik", K3, io["XB"])
        return float(np.max(np.abs(d)))

    def _shifted_plan(self) -> np.ndarray | None:
        """The previous plan (N, nu) shifted by one step (last row repeated; on a graded grid, each stage
        takes the command planned dt_s after its start): the first iterate's origin (None without a plan of
        this step's solve, e.g. after reset or a fallback)."""
        if self._plan is None or len(self._plan) != self.N:
            return None
        if self._plan_shift is not None:
            return self._plan[self._plan_shift]
        return np.vstack([self._plan[1:], self._plan[-1:]])

    @staticmethod
    def _add(sums: dict, prep: dict) -> None:
        sums["model_s"] += prep["model_s"]
        sums["condense_s"] += prep["condense_s"]

    def _prepare_timed(self, shift: bool) -> dict:
        t0 = time.perf_counter()
        out = self.prepare(shift=shift)
        self._last_prepare_s = time.perf_counter() - t0
        return out

    # ------------------------------------------------------------------ protocol
    def reset(self, estimate: StateEstimate, u_prev_kpa: np.ndarray | None = None) -> None:
        super().reset(estimate, u_prev_kpa)
        self._last_prepare_s = 0.0

    def step(self, t_s: float, estimate: StateEstimate, goal_rad: np.ndarray) -> ControlStep:
        """Iterate the SQP for this estimate and goal (see the class docstring), then prepare the next step."""
        t0 = time.perf_counter()
        check_estimate(self.params, estimate)
        goal = check_goal(self.params, goal_rad)
        st: SqpSettings = self.settings
        try:
            if not self._prepared:
                self.reset(estimate)
            elif self._recover:
                self._reinitialise(estimate)
            x0 = estimate.state_vector()
            u_force = self._u_prev.copy()          # the command in force, the same for every iteration
            origin = self._shifted_plan()
            defect = self._defect()
            sums = {"qp_s": 0.0, "model_s": 0.0, "condense_s": 0.0}
            qp_iters, it, stop, iter_est_s = 0, 0, "max_iterations", 0.0
            out = best = None
            step_kpa = float("inf")
            while True:
                ti = time.perf_counter()
                if it > 0:                          # re-linearise at the last iterate, same instant
                    self._u_prev = u_force.copy()
                    self._add(sums, self._prepare_timed(shift=False))
                    defect = self._defect()
                plan_before = self._plan
                tf = time.perf_counter()
                out = self._checked_feedback(x0, goal)     # estimate and goal checked on entry
                it += 1
                sums["qp_s"] += out.info["qp_s"]
                qp_iters += max(out.info["qp_iterations"], 0)
                if out.fallback_used:
                    if best is not None:            # a later QP failed: keep the previous iterate
                        self._plan, self._u_prev, self._have_pred = plan_before, best.u_kpa, True
                        self._make_qp()             # qpOASES's hot start may hold a broken working set
                        out = best
                    stop = "qp_failed"              # (the first QP failed: feedback() fell back)
                    break
                step_kpa = float("inf") if origin is None else float(np.max(np.abs(self._plan - origin)))
                origin, best = self._plan, out
                now = time.perf_counter()
                iter_est_s = max(iter_est_s, now - ti, (now - tf) + self._last_prepare_s)
                if step_kpa <= st.tol_kpa and defect <= st.tol_defect_rad_s2:
                    stop = "converged"
                    break
                if it >= st.max_iterations:
                    break
                if (now - t0) + iter_est_s + self._last_prepare_s > st.budget_s:
                    stop = "time"
                    break
            latency = time.perf_counter() - t0
            t1 = time.perf_counter()
            self._add(sums, self._prepare_timed(shift=True))
        except Exception as exc:  # a solver/evaluation error: hold, report, re-initialise next step
            return self._exception_step(t0, exc)
        self._note_outcome(out.fallback_used)
        t2 = time.perf_counter()
        info = dict(out.info)
        info.update(latency_s=latency, prepare_s=t2 - t1, qp_iterations=qp_iters, sqp_iterations=it,
                    sqp_converged=stop == "converged", sqp_stop=stop, sqp_step_kpa=step_kpa,
                    sqp_defect_rad_s2=defect, **sums)
        info["overhead_s"] = (t2 - t0) - sums["model_s"] - sums["condense_s"] - sums["qp_s"]
        return ControlStep(out.u_kpa, out.x_pred, out.status, t2 - t0, it, out.fallback_used, info)
