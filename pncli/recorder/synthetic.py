"""A synthetic record with every topic, for tests, docs and trying the viewers.

The values are smooth made-up signals (not a simulation); the geometry is a plain
6-6 layout.  ``python -m pncli.recorder.synthetic OUT.mcap [SECONDS]`` writes one.
"""

from __future__ import annotations

import sys

import numpy as np

from pncli.recorder.writer import Recorder

__all__ = ["demo_geometry", "demo_metadata", "write_demo_record"]


def demo_geometry(centre_height_m: float = 0.0046) -> dict:
    """A ``geometry`` metadata record: 6-6 joints, centre height, shell radius."""
    ab = np.radians([9.0, 111.0, 129.0, 231.0, 249.0, 351.0])
    ap = np.radians([48.0, 72.0, 168.0, 192.0, 288.0, 312.0])
    base = np.stack([0.052 * np.cos(ab), 0.052 * np.sin(ab), np.zeros(6)], 1)
    plat = np.stack([0.063 * np.cos(ap), 0.063 * np.sin(ap), np.full(6, 0.0578 - centre_height_m)], 1)
    return {"base_joints_m": base.tolist(), "platform_joints_m": plat.tolist(),
            "centre_height_m": centre_height_m, "shell_radius_m": 0.07}


def demo_metadata() -> dict:
    """Metadata records of the demo record (``run``, ``rig``, ``geometry``)."""
    return {"run": {"experiment": "demo", "backend": "synthetic", "seed": 0},
            "rig": {"geometry": {"base_radius_m": 0.052, "platform_radius_m": 0.063}},
            "geometry": demo_geometry()}


def write_demo_record(path, seconds: float = 3.0, period_s: float = 0.01, finish: bool = True,
                      **recorder_kw) -> Recorder:
    """Write a record holding every topic, one message per topic per tick.

    Parameters
    ----------
    path : str or Path
    seconds, period_s : float
        Duration and tick, s.
    finish : bool
        Finish the record (status ``completed``); otherwise return it open.
    **recorder_kw
        Passed to :class:`~pncli.recorder.writer.Recorder`.

    Returns
    -------
    Recorder
    """
    recorder_kw.setdefault("centre_height_m", 0.0046)
    rec = Recorder(path, demo_metadata(), {"experiment.toml": b"name = 'demo'\n"}, **recorder_kw)
    k6 = np.arange(6)
    for k in range(int(round(seconds / period_s))):
        t = k * period_s
        h = np.array([1e-3 * np.sin(t), 5e-4 * np.cos(t), 2e-3 * np.sin(2 * t),
                      0.02 * np.sin(t), 0.01 * np.cos(t), 0.01 * np.sin(0.5 * t)])
        f = abs(np.sin(t))
        rod = 0.0075 + 1e-3 * np.sin(t + k6)
        p = 1.5e5 + 2e4 * np.sin(t + k6)
        rec.log("/sensors", t, seq=k, rod_m=rod, pressure_Pa=p, force_N=f, faults=0, applied_seq=k - 1)
        rec.log("/command", t, seq=k, duties=0.5 + 0.4 * np.sin(t + k6), armed=k > 10)
        rec.log("/controller", t, h_ref=h, h_d=h, h_model=0.95 * h, h=1.02 * h,
                sl_d_m_per_s=1e-3 * np.cos(t + k6), p_cmd_Pa=p, dob_N=0.1 * np.sin(t + k6),
                fk_iterations=3, fk_residual_m=1e-10)
        rec.log("/estimate", t, f_link_N=f * np.ones(6) / 6, f_m=np.r_[0, 0, -f, 0, 0, 0],
                force_norm_N=1.05 * f, alpha_rad=0.1, beta_rad=0.2, valid=f > 0.1)
        h_dot = np.array([1e-3 * np.cos(t), -5e-4 * np.sin(t), 4e-3 * np.cos(2 * t),
                          0.02 * np.cos(t), -0.01 * np.sin(t), 0.005 * np.cos(0.5 * t)])
        rec.log("/truth/pose", t, h=h, h_dot=h_dot)
        rec.log("/truth/legs", t, rod_m=rod, rod_velocity_m_per_s=1e-3 * np.cos(t + k6),
                pressure_Pa=p, temperature_K=293.15 + np.sin(t + k6), air_mass_kg=1e-6 * (1 + k6),
                mdot_in_kg_per_s=1e-5 * np.ones(6), mdot_out_kg_per_s=5e-6 * np.ones(6),
                valve_open_fraction=0.5 + 0.4 * np.sin(t + k6))
        rec.log("/truth/external", t, finger_force_N=f, contact_point_m=[0.0, 0.0, 0.0746],
                link_force_N=f * np.ones(6) / 6)
        rec.log_pose(t, h)
        rec.log_contact(t, [0.0, 0.0, 0.0746], [0.0, 0.0, -f])
        if k % 100 == 0:
            rec.event(t, f"phase {k // 100}")
    if finish:
        rec.finish({"checks": {"demo": True}})
    return rec


if __name__ == "__main__":  # pragma: no cover
    write_demo_record(sys.argv[1], float(sys.argv[2]) if len(sys.argv) > 2 else 10.0)
    print(sys.argv[1])
