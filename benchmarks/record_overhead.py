"""Cost of recording in the simulated tick loop.

The loop is the one ``pncli run`` runs (:class:`pncli.experiments.session.Session`:
simulated rig, Fig. 3 position controller, zero reference; per tick it logs
``/controller``, ``/tf``, ``/sensors``, ``/command``, ``/truth/pose``,
``/truth/legs``, ``/truth/external``).  It is run alternately with a real
:class:`~pncli.recorder.Recorder` and with a null recorder (same calls, no work),
``--repeats`` times ``--ticks`` ticks each, in one process (warm JIT), and measured
two ways:

- *inside* (the headline figure): the time spent inside the recorder's calls, timed
  around each call, less the same timing around the null recorder's calls, as a share
  of the loop (null loop time plus that);
- *cpu*: the CPU time of the loop and ``finish`` with the recorder less without it
  (medians), of every thread of the process (``cpu_us_per_tick``: the recorder's
  chunk thread, which compresses and writes, included) and of the loop's thread alone
  (``loop_thread_cpu_us_per_tick``); on a shared machine CPU time is much steadier
  than wall time;
- *loop*: the loop's wall time with the recorder less without it (medians).  On a
  shared machine the plant's own speed drifts by tens of microseconds per tick
  between runs, so this one is noisy; it also includes indirect costs (caches).

``finish`` (summary record, footer, fsync) is outside the timed loop.  BLAS, OpenMP
and numba use one thread (as in ``benchmarks/sim_rtf.py``): an idle BLAS thread
spinning on the second core makes the loop time noisier.

``--run EXPERIMENT`` measures a whole ``pncli run EXPERIMENT`` instead (in this
process, into a temporary folder): its wall time and the time spent in the
recorder's methods (constructor, logging, ``flush``, ``finish``) and in the per-tick
writer it makes (:meth:`~pncli.recorder.Recorder.tick_writer`, which the loop logs
through), in wall time and in the CPU time of the run's thread (``percent_of_run_cpu``:
steadier on a shared machine; the recorder's chunk thread, which compresses, is not in it).

Usage::

    python benchmarks/record_overhead.py [--json] [--ticks N] [--repeats N]
                                         [--compression zstd|lz4|none]
    python benchmarks/record_overhead.py --run step-response [--json]
    python benchmarks/record_overhead.py --replay [--json]
    python benchmarks/record_overhead.py --replay-blocks [--json]

``--replay`` measures the recorder alone (:func:`measure_replay`): recorded session values
logged through a fresh recorder, CPU time of the logging thread per tick;
``--replay-blocks`` (:func:`measure_replay_blocks`) the same for the simulator's compiled
blocks of ticks, the path a simulated ``pncli run`` takes.
"""

from __future__ import annotations

import os

for _v in ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import copy  # noqa: E402
import json  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from pncli.backends.sim import SimBackend  # noqa: E402
from pncli.control.params import load_controller  # noqa: E402
from pncli.control.position import PositionController  # noqa: E402
from pncli.experiments.session import Session  # noqa: E402
from pncli.plant.params import load_rig  # noqa: E402
from pncli.recorder import Recorder, open_record  # noqa: E402

__all__ = ["NullRecorder", "TimedRecorder", "run_loop", "measure", "measure_run", "measure_replay",
           "measure_replay_blocks", "main"]

_perf = time.perf_counter


def _nothing(*args, **fields):
    pass


class NullRecorder:
    """Takes the recorder's calls and does nothing (the loop without recording)."""

    write_failure = None   # never fails: the session checks it every tick

    def tick_writer(self, messages):
        return _nothing

    def log(self, topic, t_s, **fields):
        pass

    def log_pose(self, t_s, h):
        pass

    def log_contact(self, t_s, point_m, force_N):
        pass

    def event(self, t_s, text):
        pass


class TimedRecorder:
    """Forwards to ``inner`` and adds up the time spent in its calls (``seconds``)."""

    def __init__(self, inner):
        self.inner, self.seconds = inner, 0.0

    @property
    def write_failure(self):
        return self.inner.write_failure

    def tick_writer(self, messages):
        write = self.inner.tick_writer(messages)

        def timed(t_s, *values):
            t0 = _perf()
            write(t_s, *values)
            self.seconds += _perf() - t0
        return timed

    def log(self, topic, t_s, **fields):
        t0 = _perf()
        self.inner.log(topic, t_s, **fields)
        self.seconds += _perf() - t0

    def log_pose(self, t_s, h):
        t0 = _perf()
        self.inner.log_pose(t_s, h)
        self.seconds += _perf() - t0

    def log_contact(self, t_s, point_m, force_N):
        t0 = _perf()
        self.inner.log_contact(t_s, point_m, force_N)
        self.seconds += _perf() - t0

    def event(self, t_s, text):
        t0 = _perf()
        self.inner.event(t_s, text)
        self.seconds += _perf() - t0


def record_metadata(rig) -> dict:
    """The metadata a run's record has that changes what is logged: ``run`` and
    ``geometry`` (with it the recorder also writes ``/scene`` and ``/legs``)."""
    from pncli.kinematics.geometry import StewartGeometry
    g = StewartGeometry(rig.geometry, rig.cylinder.stroke_m)
    return {"run": {"experiment": "benchmark"},
            "geometry": {"base_joints_m": (g.base + [0, 0, g.centre_height_m]).tolist(),
                         "platform_joints_m": g.plat.tolist(), "centre_height_m": g.centre_height_m,
                         "shell_radius_m": rig.platform.shell_radius_m}}


def run_loop(recorder, ticks: int, rig=None, cp=None) -> float:
    """Wall time of ``ticks`` simulated ticks logging to ``recorder``, s."""
    rig = rig if rig is not None else load_rig()
    cp = cp if cp is not None else load_controller()
    backend = SimBackend(rig, seed=0)
    session = Session(backend, PositionController(cp, backend.plant.geometry), recorder)
    zero = np.zeros(6)
    with backend:
        session.first()
        t0 = _perf()
        session.run(ticks, lambda t: zero)
        return _perf() - t0


def measure(ticks: int = 1500, repeats: int = 7, compression: str = "zstd") -> dict:
    """Run the comparison (see the module docstring); all times in us per tick.

    Returns
    -------
    dict
        ``inside_us_per_tick`` and ``inside_percent_of_loop`` (from the in-call times),
        ``loop_us_per_tick_recording`` / ``_null`` (medians), ``recording_us_per_tick``
        and ``percent_of_loop`` (from the loop times), ``messages_per_tick``,
        ``bytes_per_tick`` (on disk), ``ticks``, ``repeats``, ``compression``.
    """
    rig, cp = load_rig(), load_controller()
    run_loop(NullRecorder(), 50, rig, cp)  # JIT, caches
    loop_rec, loop_null, inside_rec, inside_null = [], [], [], []
    cpu_rec, cpu_null, main_rec, main_null = [], [], [], []   # CPU s: every thread, the loop's
    messages = size = 0
    with tempfile.TemporaryDirectory() as d:
        for r in range(repeats):
            order = ("rec", "null") if r % 2 == 0 else ("null", "rec")
            for what in order:  # plain loops
                if what == "rec":
                    path = Path(d) / f"loop{r}.mcap"
                    rec = Recorder(path, record_metadata(rig), compression=compression,
                                   centre_height_m=record_metadata(rig)["geometry"]["centre_height_m"])
                    c0, m0 = time.process_time(), time.thread_time()
                    loop_rec.append(run_loop(rec, ticks, rig, cp))
                    rec.finish()   # the last chunks (compressed by the recorder's thread) included
                    cpu_rec.append(time.process_time() - c0)
                    main_rec.append(time.thread_time() - m0)
                    size = path.stat().st_size
                    rd = open_record(path)
                    messages = sum(rd.message_count(t) for t in rd.topics())
                    path.unlink()
                else:
                    c0, m0 = time.process_time(), time.thread_time()
                    loop_null.append(run_loop(NullRecorder(), ticks, rig, cp))
                    cpu_null.append(time.process_time() - c0)
                    main_null.append(time.thread_time() - m0)
            for what in order:  # the same, timing each recorder call
                if what == "rec":
                    rec = Recorder(Path(d) / f"timed{r}.mcap", record_metadata(rig),
                                   compression=compression)
                    timed = TimedRecorder(rec)
                    run_loop(timed, ticks, rig, cp)
                    rec.finish()
                    inside_rec.append(timed.seconds)
                else:
                    timed = TimedRecorder(NullRecorder())
                    run_loop(timed, ticks, rig, cp)
                    inside_null.append(timed.seconds)
    us = 1e6 / ticks
    rec_loop, null_loop = float(np.median(loop_rec)) * us, float(np.median(loop_null)) * us
    inside = float(np.median(np.subtract(inside_rec, inside_null))) * us
    cost = rec_loop - null_loop
    return {
        "inside_us_per_tick": round(inside, 1),
        "inside_percent_of_loop": round(100.0 * inside / (null_loop + inside), 2),
        "loop_us_per_tick_recording": round(rec_loop, 1),
        "loop_us_per_tick_null": round(null_loop, 1),
        "recording_us_per_tick": round(cost, 1),
        "cpu_us_per_tick": round((float(np.median(cpu_rec)) - float(np.median(cpu_null))) * us, 1),
        "loop_thread_cpu_us_per_tick": round((float(np.median(main_rec)) - float(np.median(main_null))) * us, 1),
        "null_loop_cpu_us_per_tick": round(float(np.median(main_null)) * us, 1),
        "percent_of_loop": round(100.0 * cost / rec_loop, 2),
        "messages_per_tick": round(messages / ticks, 2),
        "bytes_per_tick": round(size / ticks, 1),
        "ticks": ticks, "repeats": repeats, "compression": compression,
    }


def measure_run(experiment: str) -> dict:
    """Wall time of ``pncli run EXPERIMENT`` and the part of it spent in the recorder.

    Returns
    -------
    dict
        ``run_wall_s``, ``recorder_s``, ``percent_of_run``, ``ticks`` (messages on
        ``/sensors``), ``experiment``.
    """
    import pncli.recorder.writer as writer
    from pncli.app.cli import main as cli_main

    spent = [0.0, 0.0]   # wall, CPU of this thread
    _cpu = time.thread_time

    def timed(fn):
        def call(*args, **kw):
            t0, c0 = _perf(), _cpu()
            try:
                return fn(*args, **kw)
            finally:
                spent[0] += _perf() - t0
                spent[1] += _cpu() - c0
        return call

    def timed_tick_writer(self, messages, _make=timed(writer.Recorder.tick_writer)):
        write = _make(self, messages)
        timed_write = timed(write)  # making the writer and every call of it
        if getattr(write, "block", None) is not None:   # and of its block writer (the simulator's blocks)
            timed_write.block = timed(write.block)
        return timed_write

    originals = {}
    for name in ("__init__", "log", "log_pose", "log_contact", "event", "flush", "finish",
                 "tick_writer"):
        originals[name] = getattr(writer.Recorder, name)
        setattr(writer.Recorder, name,
                timed_tick_writer if name == "tick_writer" else timed(originals[name]))
    try:
        with tempfile.TemporaryDirectory() as d:
            out = Path(d) / "run"
            import contextlib
            import io
            with contextlib.redirect_stdout(io.StringIO()):
                t0, c0 = _perf(), _cpu()
                try:
                    cli_main(["run", experiment, "--out", str(out), "--json"])
                except SystemExit as e:  # the command line ends with sys.exit
                    if e.code not in (0, None):
                        raise
                wall, cpu = _perf() - t0, _cpu() - c0
            ticks = open_record(out / "record.mcap").message_count("/sensors")
    finally:
        for name, fn in originals.items():
            setattr(writer.Recorder, name, fn)
    return {"run_wall_s": round(wall, 3), "recorder_s": round(spent[0], 3),
            "percent_of_run": round(100.0 * spent[0] / wall, 2),
            "run_cpu_s": round(cpu, 3), "recorder_cpu_s": round(spent[1], 3),
            "percent_of_run_cpu": round(100.0 * spent[1] / cpu, 2),
            "recorder_cpu_us_per_tick": round(1e6 * spent[1] / max(ticks, 1), 1), "ticks": ticks,
            "experiment": experiment}


def measure_replay(ticks: int = 1000, repeats: int = 7) -> dict:
    """The recorder alone on recorded session values: CPU time of this thread per tick.

    ``ticks`` ticks of the session loop (simulated rig, Fig. 3 controller, a 2 mm z ramp
    over the first second, so that ``/legs`` is written as the platform moves) are captured
    once; then each repeat logs them through a fresh :class:`Recorder`'s tick writer, the
    same calls the session makes, and flushes (every message encoded, its chunks handed
    to the writer).  No plant runs in between, so the figure is the recorder's own, and
    CPU time (``time.thread_time``) keeps it steady on a shared machine; the recorder's
    chunk thread (zstd) is not in it.  The same file run against an older source tree
    (``PYTHONPATH``) measures that tree's recorder on the same values.
    """
    rig, cp = load_rig(), load_controller()
    captured = []

    class Capture(NullRecorder):
        def tick_writer(self, messages):
            return lambda t_s, *values: captured.append((t_s, values))

    backend = SimBackend(rig, seed=0)
    session = Session(backend, PositionController(cp, backend.plant.geometry), Capture())
    with backend:
        session.first()
        session.run(ticks, lambda t: np.array([0.0, 0.0, 2e-3 * min(t, 1.0), 0.0, 0.0, 0.0]))
    meta = record_metadata(rig)
    from pncli.experiments.session import TICK_MESSAGES as _TICK
    per_tick = []
    with tempfile.TemporaryDirectory() as d:
        for r in range(repeats + 1):   # the first: caches, the kernel loaded
            rec = Recorder(Path(d) / f"replay{r}.mcap", meta, centre_height_m=meta["geometry"]["centre_height_m"])
            write = rec.tick_writer(_TICK)
            c0 = time.thread_time()
            for t_s, values in captured:
                write(t_s, *values)
            rec.flush()
            per_tick.append((time.thread_time() - c0) / len(captured))
            rec.finish()
    us = [1e6 * x for x in per_tick[1:]]
    return {"recorder_cpu_us_per_tick": round(float(np.median(us)), 1),
            "runs_us_per_tick": [round(x, 1) for x in us], "ticks": len(captured), "repeats": repeats}


def measure_replay_blocks(ticks: int = 3300, repeats: int = 7) -> dict:
    """The recorder alone on the simulator's blocks: CPU time of this thread per tick.

    As :func:`measure_replay`, for the path a simulated run takes: ``ticks`` ticks of the
    session run as compiled blocks (:mod:`pncli.experiments.sim_block`), the platform
    moving all the time (z 2 mm and roll 0.02 rad at 0.5 Hz, so that ``/legs`` is written
    every 40 ms), captured once as the block writer's calls (``write.block``, ``/legs`` among
    its extras); each repeat logs them through a fresh :class:`Recorder` and flushes.
    """
    rig, cp = load_rig(), load_controller()
    meta = record_metadata(rig)
    captured = []

    class Capture(NullRecorder):
        def tick_writer(self, messages):
            def write(t_s, *values):   # the first tick (the controller starts in Python)
                captured.append((t_s, copy.deepcopy(values), False))

            def block(t_s, *values, extras=()):
                captured.append((np.array(t_s), [None if v is None else tuple(np.array(a) for a in v)
                                                 for v in values], True))
            write.block = block
            return write

    def ref(t):
        w = np.sin(np.pi * t)
        return np.array([0.0, 0.0, 2e-3 * w, 0.02 * w, 0.0, 0.0])

    backend = SimBackend(rig, seed=0)
    session = Session(backend, PositionController(cp, backend.plant.geometry), Capture())
    with backend:
        session.first()
        session.run(ticks, ref)
    from pncli.experiments.session import TICK_MESSAGES as _TICK
    per_tick, n = [], sum(len(t) if is_block else 1 for t, _, is_block in captured)
    with tempfile.TemporaryDirectory() as d:
        for r in range(repeats + 1):   # the first: caches, the kernels loaded
            rec = Recorder(Path(d) / f"blocks{r}.mcap", meta, centre_height_m=meta["geometry"]["centre_height_m"])
            write = rec.tick_writer(_TICK)
            c0 = time.thread_time()
            for t_s, values, is_block in captured:
                if is_block:
                    write.block(t_s, *values)
                else:
                    write(t_s, *values)
            rec.flush()
            per_tick.append((time.thread_time() - c0) / n)
            legs = rec._slots.get("/legs", [0])[0]
            rec.finish()
    us = [1e6 * x for x in per_tick[1:]]
    return {"recorder_cpu_us_per_tick": round(float(np.median(us)), 2),
            "runs_us_per_tick": [round(x, 2) for x in us], "ticks": n, "blocks": sum(b for *_, b in captured),
            "legs_messages": legs, "repeats": repeats}


def main(argv=None) -> None:
    """Command line entry point."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print JSON only")
    ap.add_argument("--ticks", type=int, default=1500)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--compression", default="zstd", choices=("zstd", "lz4", "none"))
    ap.add_argument("--run", metavar="EXPERIMENT", help="measure a whole pncli run instead")
    ap.add_argument("--replay", action="store_true",
                    help="the recorder alone on recorded session values (CPU time per tick)")
    ap.add_argument("--replay-blocks", action="store_true",
                    help="the recorder alone on the simulator's compiled blocks (CPU time per tick)")
    a = ap.parse_args(argv)
    if a.replay_blocks:
        res = measure_replay_blocks(repeats=a.repeats)
        print(json.dumps(res) if a.json else
              f"recorder alone, blocks: {res['recorder_cpu_us_per_tick']} us of CPU per tick ({res['ticks']} ticks, "
              f"{res['legs_messages']} /legs)")
        return
    if a.replay:
        res = measure_replay(min(a.ticks, 1000), a.repeats)
        print(json.dumps(res) if a.json else
              f"recorder alone: {res['recorder_cpu_us_per_tick']} us of CPU per tick ({res['ticks']} ticks)")
        return
    if a.run:
        res = measure_run(a.run)
        if a.json:
            print(json.dumps(res))
        else:
            print(f"pncli run {a.run}: {res['run_wall_s']} s of wall time ({res['ticks']} ticks), "
                  f"{res['recorder_s']} s in the recorder = {res['percent_of_run']} % of the run")
        return
    res = measure(a.ticks, a.repeats, a.compression)
    if a.json:
        print(json.dumps(res))
    else:
        print(f"recording: {res['inside_us_per_tick']} us/tick inside the recorder's calls = "
              f"{res['inside_percent_of_loop']} % of the simulated tick loop")
        print(f"loop: {res['loop_us_per_tick_recording']} us/tick with recording, "
              f"{res['loop_us_per_tick_null']} without: {res['recording_us_per_tick']} us/tick = "
              f"{res['percent_of_loop']} % (noisy on a shared machine)")
        print(f"{res['messages_per_tick']} messages, {res['bytes_per_tick']} B on disk per tick "
              f"({res['compression']})")


if __name__ == "__main__":
    main()
