"""`pncli run step-response --backend serial` against the emulator in lock-step: same experiment."""



from pncli.emulator import DeviceModel, Emulator, PtyTransport
from pncli.experiments.registry import get_experiment
from pncli.experiments.runner import RunOptions, run_experiment
from pncli.plant.params import load_rig
from pncli.recorder import open_record


def test_step_response_over_serial_lockstep_matches_the_simulator(tmp_path):
    rig = load_rig()
    dev = DeviceModel(rig, seed=0, lockstep=True)
    tr = PtyTransport()
    emu = Emulator(dev, tr, mode="lockstep").start()
    try:
        ser = run_experiment(get_experiment("step-response"),
                             RunOptions("step-response", overrides={"axes": ["z", "roll"]}, backend="serial",
                                        port=tr.url, out=tmp_path / "serial", progress=False))
    finally:
        emu.stop()
        emu.join(2)
        tr.close()
    sims = [run_experiment(get_experiment("step-response"),
                           RunOptions("step-response", overrides={"axes": ["z", "roll"]}, seed=seed,
                                      out=tmp_path / f"sim{seed}", progress=False))
            for seed in range(8)]
    assert ser["status"] == "completed", ser["reason"]
    assert all(c["passed"] for c in ser["checks"]), [(c["name"], c["value"]) for c in ser["checks"] if not c["passed"]]
    for ax in ("z", "roll"):
        for m in ("rms_dev_pct", "steady_state_err_pct", "max_cross_coupling_pct"):
            # "within noise": inside the spread the simulator itself shows over eight seeds, widened
            # by 0.5 points or 15 % (the wire quantises duties to 1e-4 and readings to ADC counts,
            # so the two closed loops part by that much on the max-type metrics).  Eight, not three:
            # the quantised sensors make any difference (a seed's noise, the wire's rounding, even
            # floating-point round-off) flip a count within seconds, and the max-type metrics
            # then spread widely (roll's cross-coupling over seeds 0-11: 3.50-5.09 %); three seeds
            # happened to sit at one end of that range
            vals = [s_["metrics"][ax][m] for s_ in sims]
            tol = max(0.5, 0.15 * max(vals))
            assert min(vals) - tol <= ser["metrics"][ax][m] <= max(vals) + tol, (ax, m, ser["metrics"][ax][m], vals)
    t = ser["timing"]
    assert t["frames_corrupt"] == 0 and t["frames_lost"] == 0
    a, b = open_record(tmp_path / "serial" / "record.mcap"), open_record(tmp_path / "sim0" / "record.mcap")
    # the same record shape, less the simulator's truth
    assert set(a.topics()) == set(b.topics()) - {"/truth/pose", "/truth/legs", "/truth/external"}
    assert a.message_count("/sensors") == b.message_count("/sensors")
