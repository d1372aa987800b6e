"""Ctrl-C and SIGTERM during a simulation, taken at a step boundary.

Python runs a signal handler between two bytecodes, wherever the main thread is. While a
Drake simulation runs, that is often inside pybind11's argument conversion for a call from a
LeafSystem callback (``BasicVector.set_value`` ...). pybind11 reads an exception raised there
as "this overload does not match" and reports a ``TypeError: incompatible function
arguments``: the interruption is lost and the run ends as an internal error.

:func:`deferred_signals` therefore replaces, for the length of a simulation, the Python handlers
of SIGINT and SIGTERM by one that only records the signal. The simulator's monitor, called after
every step, then calls the original handler, so its exception (``KeyboardInterrupt``, the CLI's
``Terminated``, a user's own) is raised at a point where the context is consistent and the log
can be kept. A second signal before that step ends is handled at once, as before (a callback
that never returns can still be interrupted). Signals whose handler is not a Python function
(``SIG_DFL``, ``SIG_IGN``) and any call off the main thread are left as they are.

Outside a simulation (building the diagram, numpy work) the same garbling can still happen. The
command line's handlers (:func:`command_line_handlers`) therefore count the signals they
receive, and :func:`as_interruption` turns an exception raised after a signal into the
interruption it stands for, so that the run is still recorded ``interrupted``.
"""

from __future__ import annotations

import signal
import threading
from contextlib import contextmanager

#: The signals taken at a step boundary.
SIGNALS = (signal.SIGINT, signal.SIGTERM)

_received = [0, None]  # how many signals the command line's handlers took, the last one


class Terminated(KeyboardInterrupt):
    """SIGTERM, handled as Ctrl-C is: the run is recorded ``interrupted`` with its log."""


def signals_received() -> int:
    """How many SIGINT/SIGTERM the command line's handlers have taken in this process."""
    return _received[0]


def _on_signal(signum, frame):
    _received[0] += 1
    _received[1] = signum
    raise Terminated() if signum == signal.SIGTERM else KeyboardInterrupt()


@contextmanager
def command_line_handlers():
    """For the ``with`` block (main thread only): SIGTERM raises :class:`Terminated`, SIGINT
    ``KeyboardInterrupt``; both are counted (:func:`signals_received`)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {s: signal.signal(s, _on_signal) for s in SIGNALS}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def as_interruption(e: BaseException, since: int) -> BaseException:
    """``e`` itself, or, when a signal was taken after the count ``since`` and ``e`` is not
    already an interruption, the interruption that signal stands for (``e`` as its cause)."""
    if isinstance(e, KeyboardInterrupt) or _received[0] <= since:
        return e
    new = Terminated() if _received[1] == signal.SIGTERM else KeyboardInterrupt()
    new.__cause__ = e
    return new


@contextmanager
def deferred_signals(simulator=None):
    """For the ``with`` block: SIGINT and SIGTERM handled after the simulator's next step, or,
    without a simulator, at the end of the block (a run's results, written whole).

    Sets (and afterwards clears) ``simulator``'s monitor; the previous handlers are restored on
    exit, and a signal still pending then is handled at once.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    from pydrake.systems.framework import EventStatus

    previous = {s: signal.getsignal(s) for s in SIGNALS}
    previous = {s: h for s, h in previous.items() if callable(h)}
    pending: list[int] = []

    def record(signum, frame):
        if pending:  # a second signal: the step did not end, handle it now
            pending.clear()
            previous[signum](signum, frame)
            return
        pending.append(signum)

    def deliver() -> None:
        while pending:
            signum = pending.pop(0)
            previous[signum](signum, None)

    def monitor(context):
        deliver()
        return EventStatus.Succeeded()

    installed = {}
    try:
        for s in previous:
            installed[s] = signal.signal(s, record)
        if simulator is not None:
            simulator.set_monitor(monitor)
        yield
    finally:
        if simulator is not None:
            simulator.clear_monitor()
        for s, h in installed.items():
            signal.signal(s, h)
        deliver()
