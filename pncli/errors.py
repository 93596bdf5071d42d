"""Errors that the CLI turns into a one-line ``error: ...`` message and an exit code.

Exit codes (README, ``pncli --help``): 0 every check passed; 1 the run completed and a
check failed; 2 bad input or a device that cannot be reached (:class:`PncliError`);
3 stopped for safety or by a fault with a finalised record (:class:`RunAborted`,
:class:`RunFault`, :class:`DeviceFault`); 130 interrupted.
"""

import contextlib
import signal
import threading

__all__ = ["PncliError", "ConfigError", "KinematicsError", "RunAborted", "SimulationDiverged",
           "RecordWriteFailed", "RunFault", "DeviceFault", "EXIT_OK", "EXIT_CHECK_FAILED", "EXIT_BAD_INPUT",
           "EXIT_FAULT", "EXIT_INTERRUPTED", "exit_code_of", "interrupt_behind", "signals_deferred"]

EXIT_OK = 0
EXIT_CHECK_FAILED = 1
EXIT_BAD_INPUT = 2
EXIT_FAULT = 3
EXIT_INTERRUPTED = 130


class PncliError(Exception):
    """An error caused by the user's input or the environment (exit code 2, no traceback)."""

    exit_code = EXIT_BAD_INPUT


class ConfigError(PncliError):
    """A parameter or experiment file is malformed (unknown key, missing value, bad number)."""


class KinematicsError(PncliError):
    """Forward kinematics did not converge, or a pose lies outside the workspace."""


class RunAborted(PncliError):
    """A run was stopped for safety (stroke or force limit, link lost); the record is finalised."""

    exit_code = EXIT_FAULT


class SimulationDiverged(RunAborted):
    """The simulator's state became NaN or infinite: the run stops for safety."""


class RecordWriteFailed(RunAborted):
    """A write to the run's record failed (a full disk): the run stops at once."""


class RunFault(PncliError):
    """A run stopped by a fault the summary could not fully report (a full disk): exit 3."""

    exit_code = EXIT_FAULT


class DeviceFault(RunAborted):
    """The device did not do what it was asked (ARM refused or unconfirmed, watchdog trips
    beyond the re-arm budget, disarmed mid-run): a safety stop, the record is finalised."""


def exit_code_of(summary: dict) -> int:
    """The exit code a run's summary means: 0 completed with every check passed; 1 completed
    and a check failed (the link checks of a serial run among them); 3 stopped for safety or by
    a fault; 130 interrupted."""
    status = summary.get("status")
    if status == "completed":
        return EXIT_OK if all(c.get("passed") for c in summary.get("checks", [])) else EXIT_CHECK_FAILED
    if status == "interrupted":
        return EXIT_INTERRUPTED
    return EXIT_FAULT


def interrupt_behind(exc: BaseException) -> KeyboardInterrupt | None:
    """The Ctrl-C (or SIGTERM/SIGHUP) an exception stands for, or None.

    A signal whose handler raises while a numba-compiled function is running (or the Python
    helper it calls back) is pending when the function returns; CPython then raises
    ``SystemError: ... returned a result with an exception set``, one per call level, with the
    interrupt at the bottom of the chain of causes (seen once in ~15 interrupted runs).
    """
    while isinstance(exc, SystemError) and exc.__cause__ is not None:
        exc = exc.__cause__
    return exc if isinstance(exc, KeyboardInterrupt) else None


#: Signals held back by :func:`signals_deferred` (a record finalised, a block of ticks recorded).
_DEFERRED = (signal.SIGINT, signal.SIGTERM)


@contextlib.contextmanager
def signals_deferred():
    """Hold back Python-level SIGINT/SIGTERM handlers until the block is done.

    Python runs signal handlers in the main thread only, between bytecodes; inside the
    block a handler that just notes the signal replaces the installed one, which is
    called once the block is over (so ``KeyboardInterrupt`` is raised after it).  In
    other threads there is nothing to defer.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    old = {}
    try:
        for sig in _DEFERRED:   # in the try: a signal handled between two swaps still restores the first
            handler = signal.getsignal(sig)
            if callable(handler):
                old[sig] = handler
                signal.signal(sig, lambda signum, frame: caught.append(signum))
        yield
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
        for sig in dict.fromkeys(caught):
            old[sig](sig, None)
