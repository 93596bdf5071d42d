"""Send a record to rerun: a 3-D view of the rig and time-series panels.

Everything is sent with rerun's columnar API (``rr.send_columns``) on the timeline
``device_time`` (a duration, the record's own clock in s).  With ``speed > 0`` the data
goes out in slices paced in wall time (``speed`` = device seconds per wall second);
with ``speed = 0`` (and always for ``--save``) in one go.

Entities::

    world                    view coordinates (right handed, z up), base frame
    world/base               base joints and outline (static)
    world/platform           Transform3D over time (the platform pose)
    world/platform/joints    platform joints and outline (static, platform frame)
    world/platform/shell     wire hemisphere (static, platform frame)
    world/legs               6 line strips base joint -> platform joint, over time
    world/contact            contact point and force arrow, over time
    plots/hand/<x..yaw>      h, h_ref, h_model (and h_true from /truth/pose), mm or deg
    plots/links              rod displacements a..f, mm
    plots/pressure           chamber pressures a..f, gauge, kPa
    plots/duties             PWM duties a..f, 0..1
    plots/force              sensed, estimated (and true) force, N
    events                   /events as a text log

Every series of a plot has its own colour (the links' a..f those of the legs); the
estimated force is shown from the record's tare on (the last event whose text starts
with "tare"), as the figures show it: before, the estimator still carries the static
load.  ``--start/--end/--topics`` of ``pncli replay`` act on the record
(:meth:`~pncli.recorder.RecordReader.view`) before anything is built.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from pncli.errors import PncliError
from pncli.recorder.reader import RecordReader
from pncli.recorder.scene import (geometry_from_metadata, hemisphere_wire, leg_segments,
                                  pose_track)

__all__ = ["TIMELINE", "Stream", "build_streams", "blueprint", "send", "replay", "tare_time", "scene_static",
           "legs_columns"]

#: Name of the rerun timeline (duration, s).
TIMELINE = "device_time"
LINKS = "abcdef"
HAND = ("x", "y", "z", "roll", "pitch", "yaw")
_LEG_COLOURS = np.array([[230, 25, 75], [60, 180, 75], [255, 225, 25],
                         [0, 130, 200], [245, 130, 48], [145, 30, 180]], dtype=np.uint8)
#: Colours of the hand-vector series: measured, reference, model, true.
_HAND_COLOURS = {"h": [31, 119, 180], "h_ref": [110, 110, 110], "h_model": [255, 127, 14],
                 "h_true": [44, 160, 44]}
_FORCE_COLOURS = {"sensed": [20, 20, 20], "estimated": [31, 119, 180], "true": [214, 39, 40]}
#: Hand-vector components: name, unit shown, scale from the record's SI unit.
_HAND_UNITS = [("x", "mm", 1e3), ("y", "mm", 1e3), ("z", "mm", 1e3),
               ("roll", "deg", 180 / np.pi), ("pitch", "deg", 180 / np.pi), ("yaw", "deg", 180 / np.pi)]


@dataclass
class Stream:
    """One entity's time-varying data: ``make(slice)`` gives its component columns."""

    entity: str
    t_s: np.ndarray
    make: Callable[[slice], list]


def _series(rd, entity, topic, field, names, scale=1.0, static=(), colors=None, since_s=None):
    """A Scalars stream of ``field`` (``(n, k)``) plus its static SeriesLines (from
    ``since_s`` on, when given)."""
    if not rd.message_count(topic):
        return None
    arr = rd.array(topic, field) * scale
    t = rd.table(topic)["t_s"].to_numpy(float)
    if since_s is not None:
        keep = t >= since_s
        arr, t = arr[keep], t[keep]
    k = arr.shape[1]
    kw = {} if colors is None else {"colors": np.asarray(colors, dtype=np.uint8)[:k]}
    static.append((entity, rr.SeriesLines(names=list(names[:k]), **kw)))
    return Stream(entity, t, lambda sl, a=arr: [*rr.Scalars.columns(scalars=a[sl])])


def scene_static(geom) -> list[tuple[str, object]]:
    """The rig's static entities: base joints (lettered a..f) and outline, platform joints,
    outline and wire shell (platform frame)."""
    return [
        ("world/base", rr.Points3D(geom.base_joints_m, radii=0.002, labels=list(LINKS), colors=_LEG_COLOURS)),
        ("world/base/outline", rr.LineStrips3D([np.vstack([geom.base_joints_m, geom.base_joints_m[:1]])],
                                               colors=[[120, 120, 120]])),
        ("world/platform/joints", rr.Points3D(geom.platform_joints_m, radii=0.002, colors=_LEG_COLOURS)),
        ("world/platform/outline", rr.LineStrips3D(
            [np.vstack([geom.platform_joints_m, geom.platform_joints_m[:1]])], colors=[[90, 90, 200]])),
        ("world/platform/shell", rr.LineStrips3D(hemisphere_wire(geom.shell_radius_m, geom.shell_centre_m),
                                                 radii=0.0003, colors=[[170, 170, 190]])),
    ]


def legs_columns(segs: np.ndarray) -> list:
    """``LineStrips3D`` columns of legs ``(n, 6, 2, 3)``: one row of six strips per time."""
    n = len(segs)
    return [*rr.LineStrips3D.columns(strips=segs.reshape(n * 6, 2, 3), colors=np.tile(_LEG_COLOURS, (n, 1)),
                                     radii=np.full(n * 6, 0.0015)).partition([6] * n)]


def build_streams(rd: RecordReader) -> tuple[list[tuple[str, object]], list[Stream], list[str]]:
    """Everything to send for a record.

    Returns
    -------
    static : list of (entity, archetype)
        Logged once, static.
    streams : list of Stream
    notes : list of str
        What could not be drawn and why (e.g. no geometry record).
    """
    static: list = [("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP)]
    streams: list[Stream] = []
    notes: list[str] = []
    geom = geometry_from_metadata(rd.metadata)
    centre = geom.centre_height_m if geom else 0.0
    track = pose_track(rd, centre)
    if track is not None:
        streams.append(Stream("world/platform", track.t_s, lambda sl, tr=track: [
            *rr.Transform3D.columns(translation=tr.translation_m[sl], quaternion=tr.quat_xyzw[sl])]))
    else:
        notes.append("no pose in the record (/tf, /controller or /truth/pose): platform not drawn")
    if geom is None:
        notes.append("no usable 'geometry' metadata record: joints, legs and shell not drawn")
    else:
        static += scene_static(geom)
        if track is not None:
            segs = leg_segments(geom, track)                 # (n, 6, 2, 3)
            streams.append(Stream("world/legs", track.t_s, lambda sl, s=segs: legs_columns(s[sl])))
    if rd.message_count("/contact"):
        df = rd.table("/contact")
        p = df[[f"point_m_{j}" for j in range(3)]].to_numpy(float)
        f = df[[f"force_N_{j}" for j in range(3)]].to_numpy(float)
        scale = 0.005  # m/N, as the recorder's /contact arrow
        t = df["t_s"].to_numpy(float)
        streams.append(Stream("world/contact/point", t, lambda sl, p=p: [
            *rr.Points3D.columns(positions=p[sl], radii=np.full(len(p[sl]), 0.0025))]))
        streams.append(Stream("world/contact/force", t, lambda sl, p=p, f=f: [
            *rr.Arrows3D.columns(origins=p[sl] - f[sl] * scale, vectors=f[sl] * scale,
                                 colors=np.tile([[230, 40, 25]], (len(p[sl]), 1)))]))
    elif rd.message_count("/truth/external"):
        df = rd.table("/truth/external")
        p = df[[f"contact_point_m_{j}" for j in range(3)]].to_numpy(float)
        streams.append(Stream("world/contact/point", df["t_s"].to_numpy(float), lambda sl, p=p: [
            *rr.Points3D.columns(positions=p[sl], radii=np.full(len(p[sl]), 0.0025))]))
    # time series
    if rd.message_count("/controller"):
        df = rd.table("/controller")
        t = df["t_s"].to_numpy(float)
        srcs = [n for n in ("h", "h_ref", "h_model") if f"{n}_5" in df.columns]
        for i, (c, _unit, sc) in enumerate(_HAND_UNITS):
            arr = np.stack([df[f"{n}_{i}"].to_numpy(float) * sc for n in srcs], axis=1)
            static.append((f"plots/hand/{c}", rr.SeriesLines(
                names=srcs, colors=np.array([_HAND_COLOURS[n] for n in srcs], dtype=np.uint8))))
            streams.append(Stream(f"plots/hand/{c}", t, lambda sl, a=arr: [
                *rr.Scalars.columns(scalars=a[sl])]))
    if rd.message_count("/truth/pose"):
        h = rd.array("/truth/pose", "h")
        t = rd.table("/truth/pose")["t_s"].to_numpy(float)
        for i, (c, _unit, sc) in enumerate(_HAND_UNITS[:h.shape[1]]):
            static.append((f"plots/hand/{c}/truth", rr.SeriesLines(
                names=["h_true"], colors=np.array([_HAND_COLOURS["h_true"]], dtype=np.uint8))))
            streams.append(Stream(f"plots/hand/{c}/truth", t, lambda sl, a=h[:, i] * sc: [
                *rr.Scalars.columns(scalars=a[sl])]))
    tare = tare_time(rd)
    est_name = "estimated" if tare is None else f"estimated, tared at {tare:.2f} s"
    fc = _FORCE_COLOURS
    for s in (_series(rd, "plots/links", "/sensors", "rod_m", LINKS, 1e3, static, _LEG_COLOURS),
              _series(rd, "plots/pressure", "/sensors", "pressure_Pa", LINKS, 1e-3, static, _LEG_COLOURS),
              _series(rd, "plots/duties", "/command", "duties", LINKS, static=static, colors=_LEG_COLOURS),
              _series(rd, "plots/force/sensed", "/sensors", "force_N", ["sensed"], static=static,
                      colors=[fc["sensed"]]),
              _series(rd, "plots/force/estimated", "/estimate", "force_norm_N", [est_name],
                      static=static, colors=[fc["estimated"]], since_s=tare),
              _series(rd, "plots/force/true", "/truth/external", "finger_force_N", ["true"],
                      static=static, colors=[fc["true"]])):
        if s is not None:
            streams.append(s)
    if rd.message_count("/events"):
        df = rd.table("/events")
        text = df["text"].astype(str).to_numpy()
        streams.append(Stream("events", df["t_s"].to_numpy(float), lambda sl, x=text: [
            *rr.TextLog.columns(text=x[sl])]))
    return static, streams, notes


def tare_time(rd) -> float | None:
    """Device time of the record's last event whose text starts with "tare" (the
    estimator's tare, after which the estimate is the external force), or None."""
    if not rd.message_count("/events"):
        return None
    ev = rd.table("/events")
    hit = ev[ev["text"].astype(str).str.lower().str.startswith("tare")]
    return float(hit["t_s"].iloc[-1]) if len(hit) else None


def blueprint() -> rrb.Blueprint:
    """The layout: the rig in 3-D on the left, the time series on the right."""
    hand = rrb.Grid(*[rrb.TimeSeriesView(origin=f"plots/hand/{c}", name=f"hand {c} ({u})")
                      for c, u, _ in _HAND_UNITS], grid_columns=3, name="hand vector")
    rig = rrb.Grid(
        rrb.TimeSeriesView(origin="plots/links", name="links (mm)"),
        rrb.TimeSeriesView(origin="plots/pressure", name="pressures (kPa gauge)"),
        rrb.TimeSeriesView(origin="plots/duties", name="duties (0..1)"),
        rrb.TimeSeriesView(origin="plots/force", name="force (N)"),
        grid_columns=2, name="rig")
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(rrb.Spatial3DView(origin="world", name="rig 3-D"),
                         rrb.TextLogView(origin="events", name="events"), row_shares=[4, 1]),
            rrb.Vertical(hand, rig, row_shares=[1, 1]),
            column_shares=[2, 3]),
        rrb.TimePanel(timeline=TIMELINE),
        collapse_panels=False)


def send(rd: RecordReader, rec: rr.RecordingStream, speed: float = 0.0,
         slice_s: float = 0.1, sleep: Callable[[float], None] = time.sleep,
         clock: Callable[[], float] = time.monotonic) -> list[str]:
    """Send a record to an open rerun recording stream.

    Parameters
    ----------
    rd : RecordReader
    rec : rerun.RecordingStream
        With its sink already set (file, viewer, gRPC).
    speed : float
        Device seconds per wall second; 0 sends everything at once.
    slice_s : float
        Device time per paced slice, s.
    sleep, clock : callable
        ``time.sleep`` and ``time.monotonic`` (tests may pass fakes).

    Returns
    -------
    list of str
        Notes on what could not be drawn.
    """
    static, streams, notes = build_streams(rd)
    for entity, arch in static:
        rec.log(entity, arch, static=True)
    streams = [s for s in streams if len(s.t_s)]
    if not streams:
        return notes
    t0 = min(float(s.t_s.min()) for s in streams)
    t1 = max(float(s.t_s.max()) for s in streams)
    edges = [t0, t1 + 1.0] if speed <= 0 else list(np.arange(t0, t1 + slice_s, slice_s)) + [t1 + 1.0]
    order = {id(s): np.argsort(s.t_s, kind="stable") for s in streams}
    wall0 = clock()
    for a, b in zip(edges[:-1], edges[1:]):
        if speed > 0:
            wait = wall0 + (a - t0) / speed - clock()
            if wait > 0:
                sleep(wait)
        for s in streams:
            idx = order[id(s)]
            ts = s.t_s[idx]
            i, j = np.searchsorted(ts, a, "left"), np.searchsorted(ts, b, "left")
            if j <= i:
                continue
            sl = idx[i:j] if not np.all(idx[i:j] == np.arange(i, j)) else slice(i, j)
            rec.send_columns(s.entity, indexes=[rr.TimeColumn(TIMELINE, duration=ts[i:j])],
                             columns=s.make(sl))
    return notes


def replay(rd: RecordReader, *, spawn: bool = False, connect: str | None = None,
           save: str | None = None, speed: float = 1.0) -> list[str]:
    """Replay a record in rerun: spawn a viewer, connect to one, or save an .rrd.

    Parameters
    ----------
    rd : RecordReader
    spawn : bool
        Start a local viewer (the default when neither ``connect`` nor ``save`` is given).
    connect : str, optional
        gRPC URL of a running viewer, e.g. ``rerun+http://127.0.0.1:9876/proxy``.
    save : str, optional
        Write an .rrd file instead (no pacing).
    speed : float
        Pacing for ``spawn``/``connect`` (device s per wall s, 0 = as fast as possible).

    Returns
    -------
    list of str
        Notes on what could not be drawn.
    """
    run = rd.metadata.get("run", {})
    rec = rr.RecordingStream(application_id="pncli", send_properties=True)
    name = " ".join(str(run[k]) for k in ("experiment", "backend", "created_utc") if run.get(k))
    bp = blueprint()
    where = save or connect or "a spawned viewer"
    try:
        if save is not None:
            rec.save(save, default_blueprint=bp)
            speed = 0.0
        elif connect is not None:
            rec.connect_grpc(connect, default_blueprint=bp)
        else:
            rec.spawn(default_blueprint=bp)
        try:
            rec.send_recording_name(name or rd.path.stem)
            notes = send(rd, rec, speed=speed)
            rec.flush()
        finally:
            rec.disconnect()
    except (RuntimeError, OSError, ValueError) as e:
        msg = " ".join(str(e).split())
        raise PncliError(f"replay to {where} failed: {msg}") from None
    return notes
