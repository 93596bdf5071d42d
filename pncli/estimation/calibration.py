"""The link-impedance calibration file written by ``pncli identify --save``.

A TOML file holding the identified Eq. 17 (``K_i``, ``T_2``, ``T_1``), how it was
identified (link, band, fit residual, coherence, the record), and two fingerprints:

- ``geometry.fingerprint``: the rig's joint layout and stroke.  A file made on another
  geometry is refused (Eq. 5 and the reflected masses differ);
- ``controller.fingerprint``: the controller parameters that shape Eq. 4 (``m_n``,
  ``b_n``, ``T_q``, ``T_p``, ``T_c``, ``A``, period).  ``I_mp`` is a property of the
  closed loop, so a file made under another controller is refused too, when the caller
  passes the controller.

Runs load it with ``--calibration PATH`` (:func:`load_calibration`); without it they
use Eq. 17 fitted to Eq. 4 of the controller's parameters (:func:`model_calibration`).
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import tomli_w

from pncli.config.schema import load_toml
from pncli.errors import PncliError
from pncli.estimation.impedance import model_eq17
from pncli.validate import atomic_write_text

__all__ = ["resolve_calibration", "FORMAT", "LINKS", "Calibration", "geometry_fingerprint", "controller_fingerprint",
           "load_calibration", "save_calibration", "model_calibration"]

#: Format tag of the file; bumped if the layout changes.
FORMAT = "pncli-impedance-calibration/1"
#: Link names, in order.
LINKS = ("a", "b", "c", "d", "e", "f")


def _digest(values) -> str:
    text = ",".join(f"{float(v):.7e}" for v in values)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def geometry_fingerprint(geometry) -> str:
    """A short hash of the joint layout (base and platform joints, L0, stroke; 0.1 um)."""
    g = geometry
    vals = np.concatenate([np.round(np.ravel(g.base) * 1e7), np.round(np.ravel(g.plat) * 1e7),
                           np.round(np.ravel(g.L0) * 1e7), [round(g.stroke_m * 1e7)]])
    return _digest(vals)


def rig_fingerprint(rig) -> str:
    """A short hash of every simulated-rig parameter (a preset's shipped calibration goes stale with it)."""
    text = json.dumps(rig.to_dict(), sort_keys=True, default=float)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def controller_fingerprint(cp) -> str:
    """A short hash of the controller parameters that enter Eq. 4."""
    return _digest([cp.period_s, cp.m_n_kg, cp.b_n_N_s_per_m, cp.T_q_s, cp.T_p_s, cp.T_c_s, cp.area_m2])


@dataclass(frozen=True)
class Calibration:
    """An Eq. 17 link impedance and where it came from.

    Attributes
    ----------
    K_i : float
        N/m.
    T2_s, T1_s : float
        s.
    source : str
        ``"identified"`` (from a file) or ``"model"`` (Eq. 17 fitted to Eq. 4).
    link : str
        Link it was identified on ("" for the model).
    fmin_hz, fmax_hz : float
        Band of the identification (or of the fit to Eq. 4).
    fit_rms_db, fit_rms_deg : float
        Residual of the Eq. 17 fit.
    coherence_min : float
        Lowest coherence over the band (nan for the model).
    geometry_fingerprint, controller_fingerprint : str
    record : str
        Record of the identification run.
    path : str
        File it was loaded from ("" for the model).
    """

    K_i: float
    T2_s: float
    T1_s: float
    source: str = "identified"
    link: str = ""
    fmin_hz: float = float("nan")
    fmax_hz: float = float("nan")
    fit_rms_db: float = float("nan")
    fit_rms_deg: float = float("nan")
    coherence_min: float = float("nan")
    geometry_fingerprint: str = ""
    controller_fingerprint: str = ""
    rig_fingerprint: str = ""
    record: str = ""
    created_utc: str = ""
    path: str = ""

    def to_dict(self) -> dict:
        """Plain dict (for the record's metadata; nan becomes None)."""
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in asdict(self).items()}


def _num(tbl, key, where, positive=True):
    v = tbl.get(key)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise PncliError(f"{where}: malformed calibration: '{key}' must be a finite number, got {v!r}")
    if positive and v <= 0:
        raise PncliError(f"{where}: malformed calibration: '{key}' = {v:g} must be > 0")
    return float(v)


def load_calibration(path, geometry, cp=None) -> Calibration:
    """Load and check a calibration file.

    Parameters
    ----------
    path : str or Path
    geometry : StewartGeometry
        The current rig's geometry; a file for another geometry is refused.
    cp : ControllerParams or None
        When given, a file identified under other controller parameters is refused.

    Raises
    ------
    PncliError
        One-line message: missing file, not TOML, wrong format, missing or bad values,
        other geometry, other controller.
    """
    p = Path(path)
    raw = load_toml(p)  # ConfigError (a PncliError): missing / not TOML
    where = str(p)
    if raw.get("format") != FORMAT:
        raise PncliError(f"{where}: not a pncli impedance calibration (format {raw.get('format')!r}, "
                         f"expected {FORMAT!r})")
    for t in ("impedance", "identification", "geometry"):
        if not isinstance(raw.get(t), dict):
            raise PncliError(f"{where}: malformed calibration: missing table [{t}]")
    imp, ide, geo = raw["impedance"], raw["identification"], raw["geometry"]
    K_i = _num(imp, "K_i_N_per_m", where)
    T2 = _num(imp, "T2_s", where)
    T1 = _num(imp, "T1_s", where)
    link = ide.get("link")
    if link not in LINKS:
        raise PncliError(f"{where}: malformed calibration: 'identification.link' = {link!r}; allowed: a..f")
    fmin, fmax = _num(ide, "fmin_hz", where), _num(ide, "fmax_hz", where)
    fp = geo.get("fingerprint")
    if not isinstance(fp, str) or not fp:
        raise PncliError(f"{where}: malformed calibration: 'geometry.fingerprint' missing")
    here = geometry_fingerprint(geometry)
    if fp != here:
        raise PncliError(f"{where}: calibration is for another geometry (fingerprint {fp}, this rig {here}); "
                         "run `pncli identify --save` on this rig")
    cfp = (raw.get("controller") or {}).get("fingerprint", "")
    if cp is not None and cfp != controller_fingerprint(cp):
        raise PncliError(f"{where}: calibration was identified under other controller parameters "
                         f"(fingerprint {cfp or 'none'}, now {controller_fingerprint(cp)}); I_mp depends on them "
                         "(Eq. 4): re-run `pncli identify --save`")
    return Calibration(K_i=K_i, T2_s=T2, T1_s=T1, source="identified", link=link, fmin_hz=fmin, fmax_hz=fmax,
                       fit_rms_db=float(ide.get("fit_rms_db", float("nan"))),
                       fit_rms_deg=float(ide.get("fit_rms_deg", float("nan"))),
                       coherence_min=float(ide.get("coherence_min", float("nan"))),
                       geometry_fingerprint=fp, controller_fingerprint=cfp, record=str(ide.get("record", "")),
                       created_utc=str(ide.get("created_utc", "")), path=str(p))


def save_calibration(path, cal: Calibration) -> Path:
    """Write ``cal`` as TOML to ``path`` atomically (temporary file, then rename)."""
    p = Path(path)
    doc = {
        "format": FORMAT,
        "impedance": {"K_i_N_per_m": cal.K_i, "T2_s": cal.T2_s, "T1_s": cal.T1_s},
        "identification": {"link": cal.link, "fmin_hz": cal.fmin_hz, "fmax_hz": cal.fmax_hz,
                           "fit_rms_db": cal.fit_rms_db, "fit_rms_deg": cal.fit_rms_deg,
                           "coherence_min": cal.coherence_min, "record": cal.record,
                           "created_utc": cal.created_utc or _dt.datetime.now(_dt.timezone.utc).isoformat(
                               timespec="seconds")},
        "geometry": {"fingerprint": cal.geometry_fingerprint},
        "controller": {"fingerprint": cal.controller_fingerprint},
    }
    if cal.rig_fingerprint:
        doc["rig"] = {"fingerprint": cal.rig_fingerprint}
    head = ("# pncli link-impedance calibration: Eq. 17, I_mp = K_i (1 + T_2 s)^2 / (s (1 + T_1 s)),\n"
            "# identified by `pncli identify --save` (docs/identify.md). Load with --calibration PATH.\n"
            "# K_i in N/m, T_2 and T_1 in s. The fingerprints tie it to one geometry and controller.\n")
    atomic_write_text(p, head + tomli_w.dumps(doc))
    return p


def model_calibration(cp, geometry, fmin_hz: float, fmax_hz: float, T1_s: float) -> Calibration:
    """Eq. 17 fitted to Eq. 4 of controller ``cp`` over the band (used without ``--calibration``)."""
    fit = model_eq17(cp, fmin_hz, fmax_hz, T1_s)
    return Calibration(K_i=fit.K_i, T2_s=fit.T2_s, T1_s=fit.T1_s, source="model", fmin_hz=fmin_hz,
                       fmax_hz=fmax_hz, fit_rms_db=fit.rms_db, fit_rms_deg=fit.rms_deg,
                       geometry_fingerprint=geometry_fingerprint(geometry),
                       controller_fingerprint=controller_fingerprint(cp))


def resolve_calibration(path, geometry, cp, fmin_hz: float = 0.2, fmax_hz: float = 2.0,
                        T1_s: float = 0.005) -> Calibration:
    """The calibration a run uses: the file from ``identify --save`` if given, else the model.

    The model is Eq. 17 fitted to Eq. 4 of the controller over ``fmin_hz .. fmax_hz`` (the
    design values, what a rig has before it is identified).
    """
    if path:
        return load_calibration(path, geometry, cp)
    return model_calibration(cp, geometry, fmin_hz, fmax_hz, T1_s)
