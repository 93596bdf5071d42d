"""Fig. 8: the measured step response as a line, the Eq. 1 model as dots, one panel per axis."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pncli.plotting.style import legend_outside, new_figure, save

__all__ = ["plot_fig8"]

_LABEL = {"x": ("x", "mm", 1e3), "y": ("y", "mm", 1e3), "z": ("z", "mm", 1e3),
          "roll": ("roll φ", "deg", 180 / np.pi), "pitch": ("pitch θ", "deg", 180 / np.pi),
          "yaw": ("yaw ψ", "deg", 180 / np.pi)}


def plot_fig8(segs: dict, p, out_dir: Path, run: dict, others=(), prefix: str = "",
              label: str | None = None) -> list[Path]:
    """Write ``fig8a_translation.png`` and ``fig8b_rotation.png``; return their paths.

    ``others``: ``[(label, segs), ...]`` of further runs to overlay (``pncli compare``);
    ``label``: this run's name in the legend (default its backend).
    """
    name = label or f"{run.get('backend', 'pncli')}"
    out = []
    for tag, names, title in (("fig8a_translation", ("x", "y", "z"), "Fig. 8(a) horizontal (translational) direction"),
                              ("fig8b_rotation", ("roll", "pitch", "yaw"), "Fig. 8(b) rotational direction")):
        present = [n for n in names if n in segs]
        if not present:
            continue
        fig, axs = new_figure(len(present), 1, w=7.6, h_per_row=1.9, sharex=True)
        for ax, n in zip(axs[:, 0], present):
            sg = segs[n]
            i = sg["i"]
            lab, unit, sc = _LABEL[n]
            ax.plot(sg["t"], sg["h"][:, i] * sc, "-", lw=1.4,
                    label=f"measured ({name})")
            for lab_o, segs_o in others:
                if n in segs_o:
                    so = segs_o[n]
                    ax.plot(so["t"], so["h"][:, i] * sc, "--", lw=1.2, label=f"measured ({lab_o})")
            ax.plot(sg["t"][::4], sg["hm"][::4, i] * sc, "k.", ms=3.5, label="model, Eq. 1")
            zeta = p.zeta[i]
            ax.set_ylabel(f"{lab} [{unit}]")
            ax.set_title(f"{lab}: step {sg['amp'] * sc:.3g} {unit}, ωn = {p.wn_rad_per_s[i]:g} rad/s, ζ = {zeta:g}",
                         fontsize=8, loc="left")
        legend_outside(axs[0, 0])
        axs[-1, 0].set_xlabel("time after the step [s]")
        fig.suptitle(f"{title} — backend {run.get('backend', '?')}, seed {run.get('seed', '?')}", fontsize=9)
        out.append(Path(save(fig, Path(out_dir) / f"{prefix}{tag}.png")))
    return out
