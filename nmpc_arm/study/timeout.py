"""A time limit for a call, in any thread (a Dask worker runs tasks outside the main thread, where
signal.alarm cannot reach).

call_with_time_limit(fn, limit_s) arms a timer; when it fires before fn returns, an exception is raised
asynchronously in the calling thread (CPython's PyThreadState_SetAsyncExc). It is raised when that thread
next runs Python code, so a call stuck inside one long C routine stops after it returns: for a closed-loop
run, within one control step. The injected exception derives from BaseException, so the trial code's
``except Exception`` handlers cannot swallow it; it leaves as TrialTimeoutError. Python itself drops an
exception raised inside a gc callback or a ``__del__`` (Dask's GC diagnostics run one), so the expiry is
re-sent every RESEND_S (1 s) until the call has stopped.
"""

from __future__ import annotations

import ctypes
import math
import threading
from collections.abc import Callable
from typing import TypeVar

from ..errors import NmpcArmError, ParameterError

T = TypeVar("T")


class TrialTimeoutError(NmpcArmError, TimeoutError):
    """A trial ran past its time limit. Attribute: limit_s [s]."""

    def __init__(self, limit_s: float) -> None:
        self.limit_s = limit_s
        super().__init__(f"the trial ran past its time limit of {limit_s:g} s")


# [s] between expiries sent to a call that runs on past its limit: long enough for a call that is stopping to
# finish (the runner builds its partial log while the first one propagates; a second one landing there
# would replace the exception that carries it), short against any trial's limit.
RESEND_S = 1.0


class _Expired(BaseException):
    """Raised asynchronously in the limited thread (never seen outside call_with_time_limit)."""


def _async_raise(thread_id: int, exc: type[BaseException] | None) -> None:
    """Raise exc in thread thread_id at its next Python instruction; None clears a pending one."""
    ctypes.pythonapi.PyThreadState_SetAsyncExc(ctypes.c_ulong(thread_id),
                                               ctypes.py_object(exc) if exc is not None else None)


def call_with_time_limit(fn: Callable[[], T], limit_s: float | None) -> T:
    """fn(), or TrialTimeoutError when it runs longer than limit_s [s] (None: no limit)."""
    if limit_s is None:
        return fn()
    if isinstance(limit_s, bool) or not isinstance(limit_s, (int, float)) or not (math.isfinite(limit_s)
                                                                                  and limit_s > 0):
        raise ParameterError("time_limit_s", limit_s, "a finite number > 0 [s], or None", "call_with_time_limit")
    thread_id = threading.get_ident()
    lock = threading.Lock()
    done = threading.Event()
    state = {"armed": True, "fired": False}

    def watch() -> None:
        """At the limit, raise _Expired in the limited thread; again every RESEND_S while it runs on, in case
        one was swallowed (an exception raised in a gc callback or a __del__ is printed and dropped)."""
        wait_s = float(limit_s)
        while not done.wait(wait_s):
            with lock:
                if not state["armed"]:
                    return
                state["fired"] = True
                _async_raise(thread_id, _Expired)
            wait_s = RESEND_S

    watchdog = threading.Thread(target=watch, name="trial-time-limit", daemon=True)
    try:
        try:
            watchdog.start()
            return fn()
        finally:
            while True:   # disarm; a re-sent expiry may land here and is then the one that propagates
                try:
                    with lock:
                        state["armed"] = False
                    done.set()
                    break
                except _Expired:
                    continue
            if state["fired"]:
                _async_raise(thread_id, None)  # nothing left pending once disarmed
    except _Expired as expired:
        err = TrialTimeoutError(float(limit_s))
        if hasattr(expired, "partial_log"):  # the ticks a closed-loop run did (runner.partial_log)
            err.partial_log = expired.partial_log
        raise err from None
