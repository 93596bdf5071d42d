"""What ``pncli fit-rig`` writes: the fitted rig file and a figure per record.

:func:`write_rig_toml` copies the start rig file line by line and replaces the value and
source of every fitted entry (``source = "fitted by pncli fit-rig from <records>: ..."``
with the standard error and the strong correlations); a parameter the records could not
identify keeps its value and gets the reason appended to its source.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

from pncli.fitrig.fit import FitResult
from pncli.fitrig.params import PARAMETERS
from pncli.plant.params import RigParams
from pncli.validate import atomic_write_text

__all__ = ["write_rig_toml", "rig_toml_text", "record_figure"]

_LINE = re.compile(r'^(?P<key>[A-Za-z0-9_]+)\s*=\s*(?P<rest>.*)$')


def _quote(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', "'") + '"'


def _old_source(rest: str) -> str:
    m = re.search(r'source\s*=\s*"((?:[^"\\]|\\.)*)"', rest)
    return m.group(1) if m else ""


def rig_toml_text(start_text: str, fitted: RigParams, res: FitResult, records: list[str]) -> str:
    """The start rig file's text with the fitted entries replaced (see the module docstring)."""
    src = ", ".join(records)
    notes: dict[str, tuple[float, str, bool]] = {}   # "section.key" -> (value, source text, replace source)
    for n in res.names:
        p = PARAMETERS[n]
        if n in res.unidentified:
            for key in p.keys:
                notes[key] = (math.nan, f"; pncli fit-rig from {src}: {n} not identifiable "
                                        f"({res.unidentified[n]}), kept", False)
            continue
        se = res.rel_se.get(n, math.nan)
        rs = res.resolution.get(n, math.nan)
        corr = [f"{b if a == n else a} (r = {r:+.2f})" for a, b, r in res.correlations if n in (a, b)]
        text = (f"fitted by pncli fit-rig from {src}: {n} = {res.value[n]:.5g} {p.unit} "
                f"+- {se * 100:.2g} % (1 standard error from the Jacobian; resolution {rs * 100:.2g} %), "
                f"prior {res.prior[n]:.5g}")
        if corr:
            text += "; correlated with " + ", ".join(corr)
        for key in p.keys:
            sec, k = key.split(".")
            v = float(getattr(getattr(fitted, sec), k))
            t = text
            if n == "mass" and key != "platform.mass_kg":
                t = f"scaled with the fitted platform.mass_kg ({text})"
            if n == "dead_volume":
                t = text + "; written as the port volume: the fitted dead volume minus the tube's"
            notes[key] = (v, t, True)
    out = []
    section = ""
    for line in start_text.splitlines():
        s = line.strip()
        if s.startswith("[") and s.endswith("]"):
            section = s[1:-1].strip()
        m = _LINE.match(s)
        if section and m and f"{section}.{m.group('key')}" in notes:
            v, t, replace = notes[f"{section}.{m.group('key')}"]
            if replace:
                line = f"{m.group('key')} = {{ value = {v!r}, source = {_quote(t)} }}"
            else:
                old = _old_source(m.group("rest"))
                val = re.search(r'value\s*=\s*([^,}]+)', m.group("rest"))
                val = val.group(1).strip() if val else m.group("rest").split("#")[0].strip()
                line = f"{m.group('key')} = {{ value = {val}, source = {_quote(old + t)} }}"
        elif not section and m and m.group("key") == "name":
            line = f'name = {_quote(fitted.name)}'
        out.append(line)
    return "\n".join(out) + "\n"


def write_rig_toml(path, start_path, fitted: RigParams, res: FitResult, records: list[str]) -> Path:
    text = rig_toml_text(Path(start_path).read_text(), fitted, res, records)
    atomic_write_text(path, text)
    return Path(path)


def record_figure(rec, before, after, path, title: str) -> str:
    """Recorded rods and pressures of links a and d against the simulation before and after the fit."""
    from pncli.plotting.style import new_figure, save  # matplotlib (slow to import): on the first figure

    t = np.arange(rec.n) * rec.period_s
    fig, axs = new_figure(2, 2, w=9.0, h_per_row=2.2, sharex=True)
    for c, link in enumerate((0, 3)):
        for r, (meas, b, a, scale, unit) in enumerate([
                (rec.rod_m, before.rod_m, after.rod_m, 1e3, "rod [mm]"),
                (rec.pressure_Pa, before.pressure_Pa, after.pressure_Pa, 1e-3, "pressure, gauge [kPa]")]):
            ax = axs[r, c]
            ax.plot(t, meas[:, link] * scale, color="0.2", lw=1.2, label="recorded")
            ax.plot(t, b[:, link] * scale, color="tab:red", lw=0.9, ls=":", label="start rig")
            ax.plot(t, a[:, link] * scale, color="tab:blue", lw=0.9, ls="--", label="fitted rig")
            ax.set_ylabel(f"link {'abcdef'[link]}: {unit}")
            if r == 1:
                ax.set_xlabel("time [s]")
    used = np.flatnonzero(before.used)
    if used.size and used[-1] + 1 < rec.n:
        for ax in axs.ravel():
            ax.set_xlim(0, (used[-1] + 1) * rec.period_s)
    axs[0, 0].legend(fontsize=7, loc="best")
    fig.suptitle(title, fontsize=9)
    return save(fig, path)
