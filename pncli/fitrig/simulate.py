"""The simulator driven by a record's commands, and the weighted residual of the fit.

A closed-loop record (step-response, identify) replayed open loop drifts as soon as
the parameters differ from the rig's: the pneumatic link integrates the valve flow and
nothing pulls it back; a replay restarted from a state guessed from the sensors drifts
too (the velocity and air temperature of a servo holding its pose are not measured
well enough: hundreds of micrometres within a second even on the true rig).  So a
closed-loop record is replayed from its own, known initial state (vented at rest, or
home) over its first ``horizon_s`` seconds (3 s by default: the lift from the end
stops, its most informative part), and an open-loop record over its whole length.

Sensor zero offsets are taken from the samples recorded vented at rest before the
first valve opened (what ``pncli calibrate-sensors`` does on a rig), and removed.
Residuals are divided by the sensor noise the start rig declares
(:func:`sensor_sigma`), so that at a perfect fit their mean square is about 1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pncli.errors import SimulationDiverged
from pncli.fitrig.records import FitRecord
from pncli.plant.params import RigParams
from pncli.plant.rig import SimulatedRig

__all__ = ["ReplayOptions", "horizon", "sensor_sigma", "rest_offsets", "simulate_record", "residual", "Prediction"]

#: residual of a sample whose simulation diverged, in sigmas
_DIVERGED = 1e3


@dataclass(frozen=True)
class ReplayOptions:
    """How a record is replayed: the first ``horizon_s`` seconds of a closed-loop record
    (0 = all of it; an open-loop record is always replayed whole), and whether the
    pressures enter the residual."""

    horizon_s: float = 3.0
    pressures: bool = True
    open_loop_horizon_s: float = 0.0   # 0: an open-loop record whole (the warm-up stage of the fit cuts it)


def horizon(rec: FitRecord, opts: ReplayOptions) -> int:
    """Number of samples of ``rec`` that are simulated and compared."""
    if rec.experiment == "open-loop":
        if opts.open_loop_horizon_s <= 0:
            return rec.n
        return min(rec.n, max(10, int(round(opts.open_loop_horizon_s / rec.period_s))))
    if opts.horizon_s <= 0:
        return rec.n
    return min(rec.n, max(10, int(round(opts.horizon_s / rec.period_s))))


@dataclass
class Prediction:
    rod_m: np.ndarray        # (n, 6)
    pressure_Pa: np.ndarray  # (n, 6)
    used: np.ndarray         # (n,) bool: samples compared
    diverged: bool = False


def sensor_sigma(rig: RigParams) -> tuple[float, float]:
    """Standard deviation of one rod and one pressure reading: noise and quantisation (m, Pa)."""
    s = rig.sensors
    rod = float(np.hypot(s.pot_noise_m, s.pot_resolution_m / np.sqrt(12.0)))
    pr = float(np.hypot(s.pressure_noise_Pa, s.pressure_resolution_Pa / np.sqrt(12.0)))
    return rod, pr


def rest_offsets(rec: FitRecord, rig: RigParams) -> tuple[np.ndarray, np.ndarray]:
    """Zero offsets of the rods and pressures: recorded minus simulated over the samples taken
    vented at rest before the first valve opened (the platform settling on its end stops);
    zeros when the record has none."""
    if rec.rest <= 0:
        return np.zeros(6), np.zeros(6)
    sim = SimulatedRig(rig, seed=0, initial="vented")
    rods, prs = [], []
    for j in range(rec.rest):
        rod, _, pg, _, _ = sim._aux()
        rods.append(rod)
        prs.append(pg)
        sim.step(np.zeros(6))
    k = rec.rest
    return (rec.rod_m[:k] - np.array(rods)).mean(axis=0), (rec.pressure_Pa[:k] - np.array(prs)).mean(axis=0)


def simulate_record(rig: RigParams, rec: FitRecord, opts: ReplayOptions = ReplayOptions(),
                    offsets=None) -> Prediction:
    """Replay ``rec``'s duties (and link forces) on ``rig``: rods and gauge pressures at every sample."""

    n = rec.n
    off_r, off_p = rest_offsets(rec, rig) if offsets is None else offsets
    out_r = np.zeros((n, 6))
    out_p = np.zeros((n, 6))
    used = np.ones(n, bool)
    sim = SimulatedRig(rig, seed=0, initial=rec.initial)
    if rec.link_force_N is not None:
        tt = np.arange(n) * rec.period_s
        F = rec.link_force_N

        def lf(t):
            return np.array([np.interp(t, tt, F[:, i]) for i in range(6)])
        sim.set_link_force(lf)
    n_use = horizon(rec, opts)
    used[n_use:] = False
    out_r[n_use:] = np.nan
    out_p[n_use:] = np.nan
    diverged = False
    j = 0
    try:
        for j in range(n_use):
            rod, _, pg, _, _ = sim._aux()
            out_r[j] = rod
            out_p[j] = pg
            if j + 1 < n_use:
                sim.step(rec.duties[j])
    except (SimulationDiverged, ValueError, ZeroDivisionError, FloatingPointError):
        out_r[j:n_use] = np.nan
        out_p[j:n_use] = np.nan
        diverged = True
    return Prediction(out_r + off_r, out_p + off_p, used, diverged)


def residual(rig: RigParams, rec: FitRecord, opts: ReplayOptions = ReplayOptions(), sigma=None,
             offsets=None) -> np.ndarray:
    """(simulated - recorded) / sigma over the compared samples: rods, then pressures, flattened."""
    s_rod, s_pr = sensor_sigma(rig) if sigma is None else sigma
    pred = simulate_record(rig, rec, opts, offsets)
    parts = [((pred.rod_m - rec.rod_m) / s_rod)[pred.used]]
    if opts.pressures:
        parts.append(((pred.pressure_Pa - rec.pressure_Pa) / s_pr)[pred.used])
    r = np.concatenate([p.ravel() for p in parts])
    r[~np.isfinite(r)] = _DIVERGED
    return r
