"""A record as the fit sees it: what was commanded, what was measured.

:func:`load_fit_record` reads a pncli MCAP record (simulator or serial backend) into a
:class:`FitRecord`: for every sample ``j`` the duties the device applied over the
period that follows it (the command whose ``seq`` the sample's ``applied_seq`` names;
none yet: all valves vented), the measured rods, pressures and force-sensor reading,
and the external link force the experiment applied (identify, force-estimation: the
force sensor sits on the excited link, so its reading is that force).  Records whose
plant was pushed by a finger (compliance-display, compliance-frequency) are refused:
the finger is part of what the record measures, not something it commands.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pncli.errors import PncliError
from pncli.plant.params import RigParams
from pncli.recorder.reader import open_record

__all__ = ["FitRecord", "load_fit_record", "check_geometry"]

LINKS = "abcdef"
#: experiments whose record the fit replays, and how their external force enters.
SUPPORTED = {"open-loop": None, "step-response": None, "identify": "link", "force-estimation": "link"}


@dataclass
class FitRecord:
    """One record, sampled every PWM period.

    Attributes
    ----------
    path, label : the file and a short name for figures and sources
    experiment : str
    initial : {"vented", "home"}: the plant state the run started from
    period_s : float
    duties : (n, 6) duties applied over the period after sample j
    rod_m, pressure_Pa : (n, 6) measured, as recorded
    force_N : (n,) force-sensor reading
    link_force_N : (n, 6) or None: external force along the links at the sample times
    rest : int: samples 0..rest-1 were taken vented at rest before any valve opened
    """

    path: Path
    label: str
    experiment: str
    initial: str
    period_s: float
    duties: np.ndarray
    rod_m: np.ndarray
    pressure_Pa: np.ndarray
    force_N: np.ndarray
    link_force_N: np.ndarray | None
    rest: int
    backend: str = "sim"
    meta: dict = field(default_factory=dict)

    @property
    def n(self) -> int:
        return self.rod_m.shape[0]

    @property
    def duration_s(self) -> float:
        return self.n * self.period_s


def check_geometry(rec_rig: dict | None, rig: RigParams, path) -> None:
    """Refuse a record made on another geometry (joints, stroke, bore) than ``rig``."""
    if not rec_rig:
        return
    mine = {"geometry": rig.geometry.__dict__, "cylinder": {"bore_m": rig.cylinder.bore_m,
                                                            "stroke_m": rig.cylinder.stroke_m}}
    for sec, vals in mine.items():
        theirs = rec_rig.get(sec, {})
        for k, v in vals.items():
            if k.startswith("_") or k not in theirs:
                continue
            t = float(theirs[k])
            if not math.isclose(t, float(v), rel_tol=1e-6, abs_tol=1e-12):
                raise PncliError(f"{path}: recorded on another geometry ({sec}.{k} = {t:g}, the start rig has "
                                 f"{float(v):g}); fit-rig needs records of the rig it fits")


def load_fit_record(path, rig: RigParams) -> FitRecord:
    """Read ``path`` for fitting ``rig``; a record the fit cannot replay is a PncliError."""

    p = Path(path)
    if not p.is_file():
        raise PncliError(f"LOG {str(p)!r}: no such file (a record.mcap, or a run folder holding one)")
    r = open_record(p)
    exp = str(r.metadata.get("run", {}).get("experiment", r.metadata.get("experiment", {}).get("name", "")))
    if exp not in SUPPORTED:
        raise PncliError(f"{p}: a {exp or 'unknown'!s} record; fit-rig replays {', '.join(SUPPORTED)} records "
                         "(a finger-pushed run measures the finger, it does not command it)")
    check_geometry(r.metadata.get("rig"), rig, p)
    if r.message_count("/command") == 0:
        raise PncliError(f"{p}: the record has no commands (/command is empty): nothing to replay")
    if r.message_count("/sensors") < 10:
        raise PncliError(f"{p}: the record has {r.message_count('/sensors')} sensor samples; fit-rig needs at least 10")
    cmd = r.table("/command")
    sen = r.table("/sensors")
    D = r.array("/command", "duties")
    by_seq = {int(s): i for i, s in enumerate(cmd["seq"].to_numpy())}
    applied = sen["applied_seq"].to_numpy().astype(int)
    # a serial run arms with zero-duty commands the session does not record (docs/protocol.md
    # section 8): a sample that names one of them applied zero duties
    first_cmd = min(by_seq)
    applied = np.where((applied >= 0) & (applied < first_cmd), -1, applied)
    missing = [a for a in applied if a >= 0 and a not in by_seq]
    if missing:
        raise PncliError(f"{p}: samples name {len(missing)} applied commands the record does not hold "
                         f"(first seq {missing[0]}): cannot replay")
    duties = np.array([np.clip(D[by_seq[a]], 0.0, 1.0) if a >= 0 else np.zeros(6) for a in applied])
    if not np.any(duties > 0):
        raise PncliError(f"{p}: every recorded duty is 0 (the valves never opened): nothing to fit")
    t = sen["t_s"].to_numpy()
    period = float(np.median(np.diff(t))) if len(t) > 1 else rig.valve.pwm_period_s
    if not math.isclose(period, rig.valve.pwm_period_s, rel_tol=1e-3):
        raise PncliError(f"{p}: sampled every {period * 1e3:.3g} ms, the start rig's PWM period is "
                         f"{rig.valve.pwm_period_s * 1e3:.3g} ms")
    rods = r.array("/sensors", "rod_m")
    pr = r.array("/sensors", "pressure_Pa")
    force = r.array("/sensors", "force_N")[:, 0]
    lf = None
    if SUPPORTED[exp] == "link":
        link = str(r.metadata.get("experiment", {}).get("parameters", {}).get("link", "a"))
        lf = np.zeros((len(t), 6))
        lf[:, LINKS.index(link)] = force
    backend = str(r.metadata.get("run", {}).get("backend", "sim"))
    initial = str(r.metadata.get("backend", {}).get("initial", "vented"))
    if initial not in ("vented", "home"):
        initial = "vented"
    first_open = int(np.argmax(np.any(duties > 0, axis=1)))
    rest = first_open + 1 if initial == "vented" else 0   # sample first_open is taken before that period
    label = p.parent.name if p.name == "record.mcap" else p.stem
    return FitRecord(path=p, label=label, experiment=exp, initial=initial, period_s=rig.valve.pwm_period_s,
                     duties=duties, rod_m=rods, pressure_Pa=pr, force_N=force, link_force_N=lf, rest=rest,
                     backend=backend, meta={"seed": r.metadata.get("run", {}).get("seed")})
