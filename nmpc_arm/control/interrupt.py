"""Ctrl-C during a CasADi solve.

CasADi's Ipopt interface checks for signals while it iterates: the KeyboardInterrupt that Python's SIGINT
handler raises inside a solve is caught there (``WARNING("KeyboardInterruptException")``) and the solve
returns with the status ``NonIpopt_Exception_Thrown``. A controller that falls back on a failed solve would
then swallow the user's Ctrl-C as one fallback step and run on. ``interrupt_guard`` records a SIGINT that
arrives inside its block and raises KeyboardInterrupt after it.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager


class InterruptRecord:
    """interrupted: whether a SIGINT arrived inside the guarded block."""

    interrupted = False


@contextmanager
def interrupt_guard() -> Iterator[InterruptRecord]:
    """Run the block with a SIGINT handler that records the signal and then does what the previous handler
    does (Python's default raises KeyboardInterrupt; an ignored SIGINT stays ignored); raise
    KeyboardInterrupt after the block when one arrived and nothing else raised. Off the main thread
    (where Python delivers no signals) it does nothing."""
    record = InterruptRecord()
    if threading.current_thread() is not threading.main_thread():
        yield record
        return
    previous = signal.getsignal(signal.SIGINT)
    if previous == signal.SIG_IGN:
        yield record
        return

    def handler(signum, frame):
        record.interrupted = True
        if callable(previous):
            previous(signum, frame)
        else:   # SIG_DFL or a handler not installed from Python: Python's own default
            raise KeyboardInterrupt

    signal.signal(signal.SIGINT, handler)
    try:
        yield record
    finally:
        signal.signal(signal.SIGINT, previous)
    if record.interrupted:
        raise KeyboardInterrupt
