"""Closed-loop ticks on the simulator in one compiled call per block of ticks.

On the lock-step simulator nothing of a position-control tick needs Python: the sample
is the plant's, the controller is a kernel (:func:`pncli.control.kernels.controller_step`),
the duties go back to the plant.  :func:`sim_block` runs ``n`` ticks of
:meth:`pncli.experiments.session.Session.run` (``loop=None``) in one call, each tick in
the session's order:

1. the session's guards on the sample (finite readings, rods inside the stroke guard);
2. the Fig. 3 controller on the sample and ``H_r`` (``controller_step``; Eq. 1, 2);
3. the duties cleaned as :meth:`SimBackend.send_action <pncli.backends.sim.SimBackend.send_action>`
   does (:func:`pncli.backends.sim.clean_duties`);
4. the ground truth at the sample's state (:func:`pncli.plant.truth.truth_rows`);
5. one period of the plant with the command that answered the previous sample
   (:func:`pncli.plant.core.step_period`: the backend's time rule), then the next
   sample (:func:`pncli.plant.core.aux_outputs`, :func:`pncli.plant.sensors.read_sensors`).

Open loop (:meth:`~pncli.experiments.session.Session.run_duties`) runs the same blocks
with the duties given and no guard or controller.  What it computes is what the per-tick
path computes, call for call on the same kernels
(tests/test_sim_block.py compares the records message by message); the controller
still reads only the sample.  :class:`SimBlockRunner` holds the Python side: the
reference, the finger and link forces evaluated on the block's instants (functions of
time), and the bookkeeping of the backend, the rig and its sensor model after a block.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from pncli.backends.sim import SimBackend, clean_duties
from pncli.control import kernels as CK
from pncli.control.position import PositionController, fk_failed
from pncli.plant import core
from pncli.plant.integrator import GAVE_UP
from pncli.plant.rig import all_finite, diverged, state_not_finite
from pncli.plant.sensors import read_sensors
from pncli.plant.truth import truth_rows
from pncli.samples import SensorSample

__all__ = ["sim_block", "SimBlockRunner", "BlockOutput", "OK", "NON_FINITE_READING", "OUTSIDE_STROKE",
           "FK_FAILED", "DIVERGED", "NON_FINITE_STATE"]

#: How a block ended (:func:`sim_block`'s status): all ticks done, or the tick that stopped it.
OK, NON_FINITE_READING, OUTSIDE_STROKE, FK_FAILED, DIVERGED, NON_FINITE_STATE = range(6)


@njit(cache=True)
def _keep(rod, rodv, pg, cp, aux_rod, aux_rodv, aux_pg, aux_cp):
    """Copy the plant's outputs into ``aux_*`` (element by element: a slice assignment makes numba
    compile its shape-error messages, seconds on a cold cache)."""
    for i in range(6):
        aux_rod[i] = rod[i]
        aux_rodv[i] = rodv[i]
        aux_pg[i] = pg[i]
    for i in range(3):
        aux_cp[i] = cp[i]


@njit(cache=True)
def _measure(x, valve_now, flink, prm, base, plat, L0, fing, has_finger, force_other, sens, rod_off, p_off, f_off,
             noise, k, aux_rod, aux_rodv, aux_pg, aux_cp, rod_s, p_s):
    """The plant's outputs at ``x`` into ``aux_*`` (for the truth) and the sample read from them
    into ``rod_s``, ``p_s`` (:meth:`SimulatedRig.measure <pncli.plant.rig.SimulatedRig.measure>`);
    returns ``(force sensor reading, pad force)``."""
    rod, rodv, pg, fpad, cp = core.aux_outputs(x, valve_now, 0.0, flink, prm, base, plat, L0, fing)
    _keep(rod, rodv, pg, cp, aux_rod, aux_rodv, aux_pg, aux_cp)
    force = fpad if has_finger else force_other
    f = read_sensors(rod, pg, force, rod_off, p_off, f_off, noise, k, sens[0], sens[1], sens[2], sens[3],
                     sens[4], sens[5], rod_s, p_s)
    return f, fpad


@njit(cache=True)
def sim_block(n, closed, h_ref, duty_in, fp0, fp1, fl0, fl1, fl_sum, guard,
              x, T, valve_t, coil_prev, valve_now, ev_t, ev_s, ev_n, seg_t, seg_v, prm, base, plat, L0, fing,
              has_finger, max_step, atol, open_time, last_duties, flows_in, flows_out, stats,
              sens, rod_off, p_off, f_off, noise, k_noise,
              c_prm, c_base, c_plat, c_L0, c_M, S_gr, x_gr, S_c1, x_c1, S_acc, x_acc, S_q, x_q, S_qn, x_qn,
              S_c2, x_c2, c_state,
              rod_s, p_s, f_s, active,
              ctl_out, fk, rec_rod, rec_p, rec_f, duties, truth, fpad_out, cp_out):
    """``n`` closed-loop ticks (module docstring), from the sample in ``rod_s``, ``p_s``, ``f_s[0]``.

    ``closed``: position control, ``h_ref[j]`` the reference of tick ``j``; else open loop
    (:meth:`Session.run_duties <pncli.experiments.session.Session.run_duties>`: no guards,
    no controller), ``duty_in[j]`` the duties sent.  Per tick ``j``: ``fp0[j]``, ``fp1[j]`` the finger's push and
    ``fl0[j]``, ``fl1[j]`` the link forces at the period's ends; ``fl_sum[j + 1]`` the
    force sensor's reading of the link forces at the next sample (no finger); ``guard``
    the rods' allowed range ``(lo, hi)``, m.  The plant's arrays are those of
    :func:`pncli.plant.core.step_period` (``valve_t``: opening and closing delays and the
    PWM resolution, s); ``sens`` the sensor noise and resolution of ``read_sensors``; the
    controller's arrays those of ``controller_step``.  ``active`` holds the command applied
    in the coming period (in place).

    Writes, per tick done: the controller's output rows (``ctl_out[j]``), its FK
    iterations and residual (``fk[j]``), the sample (``rec_*[j]``), the duties sent,
    the truth rows, pad force and contact point at the sample; leaves the next sample in
    ``rod_s``, ``p_s``, ``f_s``.

    Returns ``(ticks recorded, status, accepted integrator steps)``: with status ``OK`` all
    ``n``; ``NON_FINITE_READING``, ``OUTSIDE_STROKE`` or ``FK_FAILED`` at tick ``j`` give
    ``j`` (the tick is not recorded; ``fk[j]`` holds FK's iterations and residual);
    ``DIVERGED`` or ``NON_FINITE_STATE`` in the period after tick ``j`` give ``j + 1``.
    """
    aux_rod, aux_rodv, aux_pg, aux_cp = np.empty(6), np.empty(6), np.empty(6), np.empty(3)
    rod_t, pg_t = np.empty(6), np.empty(6)
    rod, rodv, pg, fpad, cp = core.aux_outputs(x, valve_now, 0.0, fl0[0], prm, base, plat, L0, fing)
    _keep(rod, rodv, pg, cp, aux_rod, aux_rodv, aux_pg, aux_cp)
    pad = fpad
    steps_total = 0
    d_period = np.empty(6)
    for j in range(n):
        if closed:
            lo_r = np.inf
            hi_r = -np.inf
            for i in range(6):
                if not (np.isfinite(rod_s[i]) and np.isfinite(p_s[i])):
                    return j, NON_FINITE_READING, steps_total
            for i in range(6):
                lo_r = min(lo_r, rod_s[i])
                hi_r = max(hi_r, rod_s[i])
            if lo_r < guard[0] or hi_r > guard[1]:
                return j, OUTSIDE_STROKE, steps_total
            it, res, ok, _clamp = CK.controller_step(c_prm, c_base, c_plat, c_L0, c_M, S_gr, x_gr, S_c1, x_c1,
                                                      S_acc, x_acc, S_q, x_q, S_qn, x_qn, S_c2, x_c2, c_state,
                                                      rod_s, p_s, h_ref[j], ctl_out[j])
            fk[j, 0] = it
            fk[j, 1] = res
            if not ok:
                return j, FK_FAILED, steps_total
        clean_duties(ctl_out[j, CK.OUT_DUTY] if closed else duty_in[j], duties[j])
        for i in range(6):
            rec_rod[j, i] = rod_s[i]
            rec_p[j, i] = p_s[i]
        rec_f[j] = f_s[0]
        truth_rows(x, aux_rod, aux_rodv, aux_pg, flows_in, flows_out, open_time, T, truth[j])
        fpad_out[j] = pad
        for i in range(3):
            cp_out[j, i] = aux_cp[i]
        try:
            steps_total += core.step_period(x, active, T, valve_t[0], valve_t[1], valve_t[2], coil_prev,
                                            valve_now, ev_t, ev_s, ev_n, seg_t, seg_v, fp0[j], fp1[j], fl0[j],
                                            fl1[j], prm, base, plat, L0, fing, max_step, atol, open_time,
                                            d_period, flows_in, flows_out, stats)
        except Exception:  # noqa: BLE001 - the integrator gave up: the caller names it
            return j + 1, DIVERGED, steps_total
        for i in range(6):
            last_duties[i] = d_period[i]
        if not all_finite(x):
            return j + 1, NON_FINITE_STATE, steps_total
        for i in range(6):
            active[i] = duties[j, i]
        f, pad = _measure(x, valve_now, fl0[j + 1], prm, base, plat, L0, fing, has_finger, fl_sum[j + 1], sens,
                          rod_off, p_off, f_off, noise, k_noise + j, aux_rod, aux_rodv, aux_pg, aux_cp, rod_t, pg_t)
        for i in range(6):
            rod_s[i] = rod_t[i]
            p_s[i] = pg_t[i]
        f_s[0] = f
    return n, OK, steps_total


@dataclass
class BlockOutput:
    """What :meth:`SimBlockRunner.run` recorded: ``ticks`` ticks, arrays with that leading length.

    ``controller`` (ticks, N_OUT, 6) the controller's output rows (``OUT_*``); ``fk``
    (ticks, 2) FK's iterations and residual; ``seq``, ``applied_seq`` (ticks,) int;
    ``rod_m``, ``pressure_Pa`` (ticks, 6), ``force_N`` (ticks,) the samples; ``duties``
    (ticks, 6) the commands; ``truth`` (ticks, 10, 6) the truth rows
    (:data:`pncli.plant.truth.TRUTH_ROWS`), ``finger_force_N`` (ticks,),
    ``contact_point_m`` (ticks, 3), ``link_force_N`` (ticks, 6).  ``status`` is the kernel's
    and ``fk_failure`` FK's ``(iterations, residual)`` at the tick that stopped it.
    """

    ticks: int
    status: int
    controller: np.ndarray
    fk: np.ndarray
    seq: np.ndarray
    applied_seq: np.ndarray
    rod_m: np.ndarray
    pressure_Pa: np.ndarray
    force_N: np.ndarray
    duties: np.ndarray
    truth: np.ndarray
    finger_force_N: np.ndarray
    contact_point_m: np.ndarray
    link_force_N: np.ndarray
    fk_failure: tuple


class SimBlockRunner:
    """Runs blocks of position-control ticks of a :class:`SimBackend` and a compiled
    :class:`PositionController` with :func:`sim_block`, and keeps both objects as the
    per-tick path would have left them.

    Parameters
    ----------
    backend : SimBackend
        Connected, armed (its first sample taken).
    controller : PositionController
        Compiled; started (it has stepped once) before a block of position control.
    guard_m : (float, float)
        The session's stroke guard on the rod readings, m.
    """

    def __init__(self, backend: SimBackend, controller: PositionController, guard_m):
        self.backend, self.ctl = backend, controller
        rig = backend.plant
        self.rig = rig
        v = rig.rig.valve
        self._valve_t = np.array([v.opening_delay_s, v.closing_delay_s, v.pwm_resolution_s])
        s = rig.sensors.s
        self._sens = np.array([s.pot_noise_m, s.pot_resolution_m, s.pressure_noise_Pa, s.pressure_resolution_Pa,
                               s.force_noise_N, s.force_resolution_N])
        self._guard = np.array(guard_m, dtype=float)

    @staticmethod
    def applies(backend, controller, loop, viewer) -> bool:
        """Whether blocks can stand for the session's ticks: the simulator and a compiled
        controller (started before a block of position control: its first step is Python),
        position control with no compliance loop or open loop, no live view."""
        return (type(backend) is SimBackend and type(controller) is PositionController and controller.compiled
                and loop is None and viewer is None)

    def error(self, out: BlockOutput, sample: SensorSample) -> Exception:
        """The error of a block the controller or the plant stopped (status ``FK_FAILED``,
        ``DIVERGED``, ``NON_FINITE_STATE``), as the per-tick path raises it."""
        if out.status == FK_FAILED:
            it, res = out.fk_failure
            return fk_failed(sample.t_s, res, it)
        if out.status == DIVERGED:
            return diverged(self.rig.t_s, GAVE_UP)
        return state_not_finite(self.rig.t_s, self.rig.x)

    def capacity(self) -> int:
        """Ticks the next block may hold: the rest of the sensor model's noise block."""
        block, k = self.rig.sensors.noise_rows()
        return len(block) - k

    def run(self, sample: SensorSample, h_ref: np.ndarray | None = None,
            duties: np.ndarray | None = None) -> tuple[BlockOutput, SensorSample]:
        """``len(h_ref)`` ticks of position control from ``sample``, or with ``duties`` (n, 6)
        ``len(duties)`` ticks of open loop (at most :meth:`capacity`); returns what they
        recorded and the session's sample after them: the next one, the one that stopped
        the block (guards, FK), or after a plant failure the last one recorded."""
        closed = duties is None
        n = len(h_ref) if closed else len(duties)
        h_ref = np.zeros((n, 6)) if h_ref is None else np.ascontiguousarray(h_ref, dtype=float)
        duties_in = np.zeros((n, 6)) if closed else np.ascontiguousarray(duties, dtype=float)
        rig, be, sm = self.rig, self.backend, self.rig.sensors
        T = rig.period_s
        k0 = rig.k
        t_ends = [((k0 + j) * T, (k0 + j) * T + T) for j in range(n + 1)]
        if rig.finger is not None:
            fp0 = np.array([rig._push(a) for a, _ in t_ends[:n]])
            fp1 = np.array([rig._push(b) for _, b in t_ends[:n]])
        else:
            fp0 = fp1 = np.zeros(n)
        fl0 = np.array([rig._flink_in(a) for a, _ in t_ends]).reshape(n + 1, 6)
        fl1 = np.array([rig._flink_in(b) for _, b in t_ends[:n]]).reshape(n, 6)
        fl_sum = (np.array([float(np.sum(f)) for f in fl0]) if rig.link_force is not None else np.zeros(n + 1))
        stats = rig.__dict__.get("integrator_stats")
        if stats is None:
            stats = rig.integrator_stats = np.zeros(3, dtype=np.int64)
        ctl = self.ctl
        noise, k_noise = sm.noise_rows()
        rod_s = np.array(sample.rod_m, dtype=float)
        p_s = np.array(sample.pressure_Pa, dtype=float)
        f_s = np.array([float(sample.force_N)])
        active = np.array(be._active, dtype=float)
        ctl_out = np.empty((n, CK.N_OUT, 6))
        fk = np.zeros((n, 2))
        rec_rod, rec_p, rec_f = np.empty((n, 6)), np.empty((n, 6)), np.empty(n)
        sent, truth = np.empty((n, 6)), np.empty((n, 10, 6))
        fpad, cp = np.empty(n), np.empty((n, 3))
        done, status, steps = sim_block(
            n, closed, h_ref, duties_in, fp0, fp1, fl0, fl1, fl_sum, self._guard,
            rig.x, T, self._valve_t, rig._coil_prev, rig._valve_now, rig._ev_t, rig._ev_s, rig._ev_n, rig._seg_t,
            rig._seg_v, rig.prm, rig._base, rig._plat, rig._L0, rig._fing, rig.finger is not None,
            rig.rig.integrator.max_step_s, core.ATOL, rig._open_time, rig._last_duties, rig._flows_in,
            rig._flows_out, stats, self._sens, sm.rod_offset_m, sm.pressure_offset_Pa, sm.force_offset_N,
            noise, k_noise, *ctl._kernel_args, rod_s, p_s, f_s, active,
            ctl_out, fk, rec_rod, rec_p, rec_f, sent, truth, fpad, cp)
        # periods stepped and samples read: a guard or FK stop is before its tick, a plant
        # failure in the period after it (SimulatedRig.step counts a non-finite period)
        stepped = done - (status == DIVERGED)
        measured = done - (status in (DIVERGED, NON_FINITE_STATE))
        rig.k += stepped
        rig.rk4_steps += int(steps)
        rig._aux_key = None
        sm.consume(measured)
        seq0 = be._k
        seq = np.arange(seq0, seq0 + done, dtype=np.int64)
        applied = seq - 1
        if done:
            applied[0] = sample.applied_seq
            be._pending = sent[done - 1].copy()
            be._pending_seq = seq0 + done - 1
            if measured:
                be._active = active.copy()
                be._active_seq = seq0 + measured - 1
        be._k += measured
        out = BlockOutput(ticks=done, status=status, controller=ctl_out[:done], fk=fk[:done], seq=seq,
                          applied_seq=applied, rod_m=rec_rod[:done], pressure_Pa=rec_p[:done], force_N=rec_f[:done],
                          duties=sent[:done], truth=truth[:done],
                          finger_force_N=fpad[:done] if rig.finger is not None else np.zeros(done),
                          contact_point_m=cp[:done] if rig.finger is not None else np.zeros((done, 3)),
                          link_force_N=fl0[:done].copy(), fk_failure=(int(fk[done, 0]), float(fk[done, 1]))
                          if status == FK_FAILED else (0, 0.0))
        if measured == done and done:   # the next sample (or the one that stopped the block) was read
            sample = SensorSample(seq=be._k, t_s=rig.t_s, rod_m=rod_s, pressure_Pa=p_s, force_N=float(f_s[0]),
                                  faults=0, applied_seq=be._active_seq)
        elif done:                      # the plant failed after the last tick recorded: its sample
            j = done - 1
            sample = SensorSample(seq=int(seq[j]), t_s=(k0 + j) * T, rod_m=rec_rod[j].copy(),
                                  pressure_Pa=rec_p[j].copy(), force_N=float(rec_f[j]), faults=0,
                                  applied_seq=int(applied[j]))
        return out, sample
