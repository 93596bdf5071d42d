"""Write docs/foxglove-layout.json: a Foxglove layout for pncli records.

Built with foxglove-sdk's layout API (``foxglove.layouts``): a 3D panel in frame
``base`` showing ``/scene`` (outlines, letters, shell), ``/legs`` and ``/contact``
with ``/tf`` moving the platform; plots of the hand vector (z measured, reference,
model), the six pressures and the forces; the ``/events`` log.  Import it in
Foxglove with Layouts > Import from file.

Usage::

    python tools/foxglove_layout.py [OUT.json]
"""

from __future__ import annotations

import sys
from pathlib import Path

import foxglove.layouts as fl

LINKS = "abcdef"
COLOURS = ["#e6194b", "#3cb44b", "#ffe119", "#0082c8", "#f58230", "#911eb4"]  # the legs'


def layout() -> fl.Layout:
    three_d = fl.ThreeDeePanel(title="rig (base frame)", config=fl.ThreeDeeConfig(
        follow_tf="base",
        topics={t: fl.BaseRendererSceneUpdateTopicSettings(visible=True) for t in ("/scene", "/legs", "/contact")},
        camera_state=fl.ThreeDeeCameraState(distance=0.35, perspective=True, phi=60.0, theta_offset=35.0,
                                            target_offset=(0.0, 0.0, 0.06), fovy=45.0, near=0.001, far=100.0)))
    hand = fl.PlotPanel(title="z (m): measured, reference, model", config=fl.PlotConfig(
        paths=[fl.PlotSeries(value="/controller.h[2]", label="z measured", color="#1f77b4"),
               fl.PlotSeries(value="/controller.h_ref[2]", label="z reference", color="#6e6e6e"),
               fl.PlotSeries(value="/controller.h_model[2]", label="z model (Eq. 1)", color="#ff7f0e")],
        show_legend=True, legend_display="top", x_axis_val="timestamp"))
    pressure = fl.PlotPanel(title="pressures a..f (Pa, gauge)", config=fl.PlotConfig(
        paths=[fl.PlotSeries(value=f"/sensors.pressure_Pa[{i}]", label=c, color=COLOURS[i])
               for i, c in enumerate(LINKS)], show_legend=True, legend_display="top", x_axis_val="timestamp"))
    force = fl.PlotPanel(title="force (N)", config=fl.PlotConfig(
        paths=[fl.PlotSeries(value="/sensors.force_N", label="sensor", color="#141414"),
               fl.PlotSeries(value="/estimate.force_norm_N", label="estimated", color="#1f77b4"),
               fl.PlotSeries(value="/truth/external.finger_force_N", label="true (sim)", color="#d62728")],
        show_legend=True, legend_display="top", x_axis_val="timestamp"))
    log = fl.LogPanel(title="events", config=fl.LogConfig(topic_to_render="/events", min_log_level=1))
    right = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(proportion=1, content=hand), fl.SplitItem(proportion=1, content=pressure),
        fl.SplitItem(proportion=1, content=force)])
    left = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(proportion=3, content=three_d), fl.SplitItem(proportion=1, content=log)])
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=1, content=left), fl.SplitItem(proportion=1, content=right)]))


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    out = Path(argv[0]) if argv else Path(__file__).resolve().parents[1] / "docs" / "foxglove-layout.json"
    out.write_text(layout().to_json() + "\n")
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
