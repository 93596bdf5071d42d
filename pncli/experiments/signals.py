"""SIGTERM and SIGHUP end a run the way Ctrl-C does.

``timeout``, systemd, container stops and a closed terminal send SIGTERM or SIGHUP,
whose default action kills the process at once: no DISARM, no summary, a record
without its index.  While :func:`terminate_as_interrupt` is active, the first such
signal raises :class:`Terminated` (a :class:`KeyboardInterrupt`) in the main thread,
so the run's ``finally`` vents the valves and finalises the record exactly as after
Ctrl-C; further ones are ignored while the run shuts down.
"""

from __future__ import annotations

import contextlib
import signal
import threading

__all__ = ["Terminated", "terminate_as_interrupt", "interrupt_reason"]

#: Signals handled like SIGINT.
SIGNALS = tuple(s for s in (getattr(signal, "SIGTERM", None), getattr(signal, "SIGHUP", None)) if s is not None)


class Terminated(KeyboardInterrupt):
    """The process received SIGTERM or SIGHUP (``signame``)."""

    def __init__(self, signame: str):
        super().__init__(signame)
        self.signame = signame


def interrupt_reason(exc: BaseException) -> str:
    """The summary's ``reason`` for an interrupt (Ctrl-C or a termination signal)."""
    if isinstance(exc, Terminated):
        return f"terminated by {exc.signame} (timeout, systemd, container stop or a closed terminal)"
    return "interrupted by the user (Ctrl-C)"


class _Guard:
    """What :func:`terminate_as_interrupt` yields: :meth:`hold` stops raising (shut-down)."""

    def __init__(self):
        self.raising = True
        self.received: list[str] = []

    def hold(self) -> None:
        """From now on a signal is only noted (the record is being finalised)."""
        self.raising = False

    def handler(self, signum, _frame):
        name = signal.Signals(signum).name
        first = not self.received
        self.received.append(name)
        if first and self.raising:
            self.raising = False
            raise Terminated(name)


@contextlib.contextmanager
def terminate_as_interrupt(signals=SIGNALS):
    """Raise :class:`Terminated` on the first of ``signals`` inside the block (main thread only).

    Yields a guard whose ``hold()`` turns later signals into no-ops (call it before
    finalising the record).  Outside the main thread (where Python cannot install
    handlers) nothing is installed.  The previous handlers are restored on exit.
    """
    guard = _Guard()
    if threading.current_thread() is not threading.main_thread():
        yield guard
        return
    old = {}
    try:
        for s in signals:
            old[s] = signal.signal(s, guard.handler)
        yield guard
    finally:
        for s, h in old.items():
            signal.signal(s, h)
