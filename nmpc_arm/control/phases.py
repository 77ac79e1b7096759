"""A two-phase controller (feedback, then preparation) run with the preparation moved out of step().

A controller with a preparation/feedback split (RealtimeNmpc: feedback(x0, goal) → the command,
prepare() → linearise and condense for the next step) normally does both in step(). On a robot that
waits in real time, the preparation belongs after the command has been sent, while the loop waits for
the next readings: ``split_phases`` returns a controller whose step() is the feedback only, and the
prepare callable to run after each send (ZmqRobot's after_send). If nothing calls prepare, the next
step() does it first, so the commands are the same either way, bit for bit.
"""

from __future__ import annotations

import inspect
import time
from collections.abc import Callable

import numpy as np

from ..signals import ControlStep, StateEstimate
from .base import Controller, check_estimate


class DeferredPreparation:
    """Controller protocol around a two-phase controller `inner` (feedback(x0, goal), prepare()):
    step() = feedback; prepare() = the inner preparation, timed. The step's info carries the inner
    feedback's info plus prepare_s / model_s / condense_s of the preparation that preceded it. A feedback
    that takes defer_rollout (RealtimeNmpc) leaves its rollout to the preparation: the step's x_pred is
    then None."""

    def __init__(self, inner) -> None:
        self.inner, self.name, self.dt_s = inner, inner.name, inner.dt_s
        self.params = getattr(inner, "params", None)
        # a feedback that can leave its rollout to the preparation (RealtimeNmpc): the command leaves sooner
        self._feedback_kw = ({"defer_rollout": True}
                             if "defer_rollout" in inspect.signature(inner.feedback).parameters else {})
        self._pending = False
        self._prep: dict = {}

    def reset(self, estimate: StateEstimate, u_prev_kpa: np.ndarray | None = None) -> None:
        self.inner.reset(estimate, u_prev_kpa)      # prepares for the first step
        self._pending, self._prep = False, {}

    def prepare(self) -> None:
        """The inner preparation for the next step (no-op when already prepared)."""
        if not self._pending:
            return
        t0 = time.perf_counter()
        split = self.inner.prepare()
        self._prep = {"prepare_s": time.perf_counter() - t0, **split}
        self._pending = False

    def step(self, t_s: float, estimate: StateEstimate, goal_rad: np.ndarray) -> ControlStep:
        self.prepare()
        t0 = time.perf_counter()
        if self.params is not None:
            check_estimate(self.params, estimate)
        out = self.inner.feedback(estimate.state_vector(), goal_rad, **self._feedback_kw)
        self._pending = True
        info = {**out.info, **self._prep}
        return ControlStep(out.u_kpa, out.x_pred, out.status, time.perf_counter() - t0, out.iterations,
                           out.fallback_used, info)


def split_phases(controller: Controller) -> tuple[Controller, Callable[[], None] | None]:
    """(DeferredPreparation(controller), its prepare) for a controller with feedback() and prepare();
    (controller, None) for any other."""
    if callable(getattr(controller, "feedback", None)) and callable(getattr(controller, "prepare", None)):
        wrapped = DeferredPreparation(controller)
        return wrapped, wrapped.prepare
    return controller, None


__all__ = ["DeferredPreparation", "split_phases"]
