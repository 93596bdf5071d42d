"""Worker processes for ``pncli run all``: the experiments and both sweeps on every core.

:class:`RunPool` is a :class:`concurrent.futures.ProcessPoolExecutor` (forked workers:
they start with the parent's imports and, after :func:`warm_up`, numba's compiled
kernels) whose workers
behave like a ``pncli run`` towards signals: a run in a worker runs in that process's
main thread, so an interrupt reaches it as ``KeyboardInterrupt`` and it vents the
valves and finalises its record as after Ctrl-C.  The workers sit in their own process
group, so a Ctrl-C at the terminal reaches only the parent, which passes it on once
(:meth:`RunPool.interrupt`) to the workers that are running something; an idle worker
ignores it (a worker killed by a signal would break the whole pool, failing the runs
of the other workers).
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import tempfile
from concurrent.futures import Future, ProcessPoolExecutor, wait
from pathlib import Path

import numpy as np

from pncli.backends.sim import SimBackend
from pncli.control.params import load_controller
from pncli.control.position import PositionController
from pncli.control.kernels import N_OUT
from pncli.experiments.session import TICK_MESSAGES, Session, block_values
from pncli.experiments.sim_block import BlockOutput
from pncli.experiments.signals import Terminated
from pncli.kinematics._kernels import platform_joints_into
from pncli.kinematics.geometry import StewartGeometry
from pncli.plant.params import load_rig
from pncli.plant.rig import warm_up as warm_up_rig
from pncli.recorder import Recorder
from pncli.samples import SensorSample

__all__ = ["RunPool", "cores", "warm_up"]

#: In a worker: ``[busy]`` while it runs a task.
_BUSY = [False]


def cores() -> int:
    """The cores this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def _warm_plant() -> None:
    """Compile (or load) the plant's kernels: one period, the sensors, the truth."""
    warm_up_rig(load_rig())


def _warm_controller() -> None:
    """Compile (or load) the controller's kernels (forward kinematics, Fig. 3) on a rest sample."""
    rig = load_rig()
    geometry = StewartGeometry(rig.geometry, rig.cylinder.stroke_m)
    ctl = PositionController(load_controller(), geometry)
    rest = SensorSample(seq=0, t_s=0.0, rod_m=np.zeros(6), pressure_Pa=np.zeros(6), force_N=0.0)
    for _ in range(2):   # the first step starts the controller (Python), the second is the kernel
        ctl.step(rest, np.zeros(6))


def _warm_recorder() -> None:
    """Compile (or load) the recorder's kernels: a block of ticks of zeros, recorded and flushed, and
    the platform joints of ``/legs``."""
    platform_joints_into(np.zeros((1, 6)), np.zeros((6, 3)), 0.0, np.empty((1, 6, 3)))
    n = 4
    z6 = np.zeros((n, 6))
    out = BlockOutput(ticks=n, status=0, controller=np.zeros((n, N_OUT, 6)), fk=np.zeros((n, 2)),
                      seq=np.arange(n, dtype=np.int64), applied_seq=np.arange(n, dtype=np.int64) - 1, rod_m=z6,
                      pressure_Pa=z6, force_N=np.zeros(n), duties=z6, truth=np.zeros((n, 10, 6)),
                      finger_force_N=np.zeros(n), contact_point_m=np.zeros((n, 3)), link_force_N=z6, fk_failure=(0, 0.0))
    with tempfile.TemporaryDirectory() as d, Recorder(Path(d) / "warm-up.mcap", {}) as rec:
        write = rec.tick_writer(TICK_MESSAGES)
        write.block(np.arange(n) * 0.01, *block_values(out, z6))
        rec.flush()


def warm_up() -> None:
    """Compile, or load from numba's cache, the kernels a run uses, in this process.

    A few closed-loop ticks of the simulated rig, recorded into a temporary file (plant,
    kinematics, controller, the session's compiled block, the recorder's kernel).  Called
    before the workers are forked, so that they start with every kernel compiled: on an
    empty cache the compilation is done once, not once per worker at the same time.  With
    two cores the plant (the longest compile) is compiled in a child process while this
    one compiles the controller and the recorder's kernel, all into numba's cache, from which
    the ticks then load them (the block, which calls the plant and the controller, is compiled
    last).  Never raises.
    """
    try:
        child = None
        if cores() >= 2:
            child = multiprocessing.get_context("fork").Process(target=_warm_plant, daemon=True)
            child.start()
        try:
            _warm_controller()
            _warm_recorder()
        finally:
            if child is not None:
                child.join()
        backend = SimBackend(load_rig(), seed=0)
        with tempfile.TemporaryDirectory() as d, Recorder(Path(d) / "warm-up.mcap", {}) as rec:
            session = Session(backend, PositionController(load_controller(), backend.plant.geometry), rec)
            with backend:
                session.first()
                session.run(3, lambda t: np.zeros(6))
    except Exception:  # noqa: BLE001 - a warm-up must never stop a run
        pass


def _idle_or_raise(signum, _frame):
    """A worker's handler of SIGINT, SIGTERM, SIGHUP outside a run (a run installs its own
    for SIGTERM and SIGHUP): interrupt the task that is running, ignore it when idle."""
    if _BUSY[0]:
        if signum == signal.SIGINT:
            raise KeyboardInterrupt
        raise Terminated(signal.Signals(signum).name)


def _init_worker() -> None:
    os.setpgrp()   # the terminal's Ctrl-C goes to the parent, which passes it on
    for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(s, _idle_or_raise)


def _task(fn, args, kwargs):
    _BUSY[0] = True
    try:
        return fn(*args, **kwargs)
    finally:
        _BUSY[0] = False


class RunPool:
    """``workers`` forked processes (default: one per core) running pncli tasks.

    Use as a context manager; :meth:`submit` as the executor's.  On leaving the block
    with an exception (an interrupt included), tasks not started are cancelled and the
    running ones are interrupted (:meth:`interrupt`) and waited for: every record is
    finalised before the parent goes on.
    """

    def __init__(self, workers: int | None = None, warm: bool = True):
        self.workers = int(workers or cores())
        if warm:
            warm_up()
        self._executor = ProcessPoolExecutor(max_workers=self.workers,
                                             mp_context=multiprocessing.get_context("fork"),
                                             initializer=_init_worker)
        self._running: dict = {}
        self._interrupted = False

    def submit(self, fn, *args, **kwargs) -> Future:
        """Run ``fn(*args, **kwargs)`` in a worker; its :class:`concurrent.futures.Future`."""
        fut = self._executor.submit(_task, fn, args, kwargs)
        self._running[fut] = True
        fut.add_done_callback(lambda f: self._running.pop(f, None))
        return fut

    def interrupt(self, signum: int = signal.SIGINT) -> None:
        """Cancel the tasks not started; pass ``signum`` to every worker, once (an idle
        one ignores it, a running task stops as a run stops after Ctrl-C)."""
        if self._interrupted:
            return
        self._interrupted = True
        for fut in list(self._running):
            fut.cancel()
        for pid in list(getattr(self._executor, "_processes", {}) or {}):
            try:
                os.kill(pid, signum)
            except OSError:
                pass

    def close(self, wait_for: bool = True) -> None:
        """Wait for the running tasks (when ``wait_for``) and stop the workers."""
        if wait_for:
            wait(list(self._running))
        self._executor.shutdown(wait=True, cancel_futures=True)

    def __enter__(self) -> "RunPool":
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc is not None:
            self.interrupt(signal.SIGTERM if isinstance(exc, Terminated) else signal.SIGINT)
            try:
                self.close()
            except KeyboardInterrupt:   # a second Ctrl-C: stop waiting
                self._executor.shutdown(wait=False, cancel_futures=True)
        else:
            self.close()
        return False
