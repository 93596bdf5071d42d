"""Real-time scheduling for the control loop and the emulator (Linux ``SCHED_FIFO``).

A 100 Hz loop on a loaded machine is delayed by whatever else runs; a real-time
priority makes the loop preempt ordinary processes when its sample arrives.  The loop
sleeps in ``select`` between samples, so it costs the others a few percent of one core,
and the kernel's RT throttling (``/proc/sys/kernel/sched_rt_runtime_us``) still bounds
it.  Needs ``CAP_SYS_NICE`` (root, or ``rtprio`` in ``/etc/security/limits.conf``).
"""

from __future__ import annotations

import os

__all__ = ["request_realtime"]


def request_realtime(priority: int) -> str:
    """Switch the calling process to ``SCHED_FIFO`` at ``priority`` (1..99; 0 = leave as is).

    Returns
    -------
    str
        What was achieved, e.g. ``"SCHED_FIFO 50"``, ``"normal"`` or
        ``"normal (SCHED_FIFO refused: Operation not permitted)"``.  Never raises.
    """
    if priority <= 0:
        return "normal"
    if not hasattr(os, "sched_setscheduler"):
        return "normal (SCHED_FIFO unsupported on this platform)"
    prio = max(1, min(int(priority), os.sched_get_priority_max(os.SCHED_FIFO)))
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
    except OSError as e:
        return f"normal (SCHED_FIFO refused: {e.strerror or e})"
    return f"SCHED_FIFO {prio}"
