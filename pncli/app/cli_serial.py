"""Click commands of the serial backend: ``emulate`` and ``calibrate-sensors``.

They are plain :class:`click.Command` objects; the main ``pncli`` group registers them
(``cli.add_command(emulate)``, ``cli.add_command(calibrate_sensors)``).
``python -m pncli.emulator`` runs ``emulate`` on its own.
"""

from __future__ import annotations

import datetime
import json
import random
import signal
import sys
import threading

import click

from pncli.backends.base import LinkLost
from pncli.backends.serial.calibrate import collect_rest_counts, offsets_from_rest
from pncli.backends.serial.host import open_serial_backend
from pncli.errors import PncliError
from pncli.protocol.calibration import save_calibration
from pncli.protocol.rt import request_realtime
from pncli.validate import atomic_write_text, check_output_file, check_timeout_s, read_input_text

__all__ = ["emulate", "calibrate_sensors", "open_serial_backend", "COMMANDS"]


def _err(line: str) -> None:
    click.echo(line, err=True)


@click.command("emulate")
@click.option("--pty", "use_pty", is_flag=True, default=False,
              help="Serve on a new pseudo-terminal (the default transport).")
@click.option("--tcp", "tcp", metavar="HOST:PORT", default=None,
              help="Serve on a loopback TCP port instead (PORT 0 = any free port).")
@click.option("--mode", type=click.Choice(["realtime", "lockstep"]), default="realtime", show_default=True,
              help="realtime: 10 ms ticks on absolute deadlines; lockstep: one tick per command (tests).")
@click.option("--seed", type=click.IntRange(0, 2 ** 32 - 1), default=0, show_default=True,
              help="Plant seed (sensor offsets and noise).")
@click.option("--rig", "rig_path", default=None, metavar="paper|light|PATH",
              help="Rig: a preset (paper, the default; light) or a rig file PATH.")
@click.option("--initial", type=click.Choice(["vented", "home"]), default="vented", show_default=True,
              help="Initial plant state.")
@click.option("--faults", "faults_path", type=click.Path(dir_okay=False), default=None,
              help="Fault plan TOML (see pncli.emulator.faults).")
@click.option("--fault-log", "fault_log", type=click.Path(dir_okay=False), default=None,
              help="Also write every injected fault to this file (JSON lines).")
@click.option("--stats", "stats_path", type=click.Path(dir_okay=False), default=None,
              help="Write device-side statistics (JSON) here on exit.")
@click.option("--rt-priority", type=click.IntRange(0, 99), default=0, show_default=True,
              help="Run the real-time clock at SCHED_FIFO priority N (Linux, needs CAP_SYS_NICE; 0 = off).")
@click.option("--firmware", "firmware", is_flag=True, default=False,
              help="Run the C reference firmware (firmware/, built with the system C compiler) in the loop "
                   "instead of the Python device model.")
def emulate(use_pty, tcp, mode, seed, rig_path, initial, faults_path, fault_log, stats_path, rt_priority,
            firmware):
    """Emulate the rig firmware on a pty or a TCP port until Ctrl-C.

    Line 1 of stdout is the port to give the host (a /dev/pts path or a socket://
    URL); faults and the final statistics go to stderr.
    """
    from pncli.emulator import (DeviceModel, Emulator, FaultInjector, PtyTransport, TcpTransport,  # slow (numba): on use, so `pncli --help` is fast
                                load_fault_plan, parse_host_port)
    from pncli.plant.params import load_rig  # slow (numba): on use, so `pncli --help` is fast

    if use_pty and tcp:
        raise click.UsageError("--pty and --tcp are exclusive")
    # outputs checked now, not at the first fault or at Ctrl-C
    if fault_log:
        check_output_file(fault_log, "--fault-log")
    if stats_path:
        check_output_file(stats_path, "--stats")
    rig = load_rig(rig_path)
    plan = load_fault_plan(faults_path) if faults_path else None
    logf = open(fault_log, "w", encoding="utf-8") if fault_log else None

    def on_fault(rec):
        _err(rec.line())
        if logf is not None:
            logf.write(json.dumps(rec.as_dict()) + "\n")
            logf.flush()

    injector = FaultInjector(plan, on_fault=on_fault)
    # boot ids are random (two emulators must not share one: a host reconnecting to a reused pty
    # path would take the other for its own device); the firmware draws its own the same way
    kw = dict(seed=seed, initial=initial, lockstep=(mode == "lockstep"),
              protocol_version=plan.protocol_version if plan else None,
              schema_hash=plan.schema_hash if plan else None)
    if firmware:
        from pncli.emulator.firmware import FirmwareDevice  # slow (numba): on use, so `pncli --help` is fast
        from pncli.emulator.firmware_loop import FirmwareEmulator  # slow (numba): on use, so `pncli --help` is fast
        try:
            device = FirmwareDevice(rig, boot_seed=random.getrandbits(32), **kw)  # builds firmware/ (cached)
        except BaseException:
            if logf is not None:
                logf.close()
            raise
        runner = FirmwareEmulator
    else:
        device = DeviceModel(rig, **kw)
        runner = Emulator
    try:
        if tcp:
            try:
                host, port = parse_host_port(tcp)
            except ValueError as e:
                raise click.BadParameter(str(e), param_hint="--tcp") from None
            try:
                transport = TcpTransport(host, port)
            except OSError as e:
                raise PncliError(f"--tcp {tcp}: cannot listen: {e.strerror or e}") from None
        else:
            transport = PtyTransport()
    except BaseException:
        if logf is not None:
            logf.close()
        raise
    emu = runner(device, transport, mode=mode, faults=injector, log=_err)
    click.echo(transport.url)
    sys.stdout.flush()
    sched = request_realtime(rt_priority)
    what = f"C firmware {device.library_path}" if firmware else "Python device model"
    _err(f"emulating rig '{rig.name}' ({what}; seed {seed}, {mode}, period {device.period_us} us, "
         f"scheduling {sched}) on {transport.url}; Ctrl-C to stop")
    old = None
    if threading.current_thread() is threading.main_thread():
        # SIGTERM stops cleanly; SIGINT is Ctrl-C even when started as a background job
        # (which inherits SIGINT ignored)
        old = (signal.signal(signal.SIGTERM, lambda *_: emu.stop()),
               signal.signal(signal.SIGINT, signal.default_int_handler))
    try:
        emu.run()
    except KeyboardInterrupt:
        emu.stopped_reason = "interrupted"
    finally:
        if old is not None:
            signal.signal(signal.SIGTERM, old[0])
            signal.signal(signal.SIGINT, old[1])
        transport.close()
        stats = emu.stats()
        if logf is not None:
            logf.close()
        _err("emulator stats: " + json.dumps(stats))
        if stats_path:
            try:
                atomic_write_text(stats_path, json.dumps(stats, indent=2))
            except OSError as e:
                raise PncliError(f"--stats {stats_path}: cannot write it ({e.strerror or e}); "
                                 "the statistics are on the line above") from None


@click.command("calibrate-sensors")
@click.option("--port", required=True, help="Serial port or socket:// URL of the rig.")
@click.option("--out", "out_path", required=True, type=click.Path(dir_okay=False),
              help="Calibration TOML to write.")
@click.option("--samples", type=click.IntRange(10, 1_000_000), default=200, show_default=True,
              help="Samples to average (100 per second).")
@click.option("--calibration", "base_path", type=click.Path(dir_okay=False), default=None,
              help="Keep the gains of this calibration file (default: the device's nominal gains).")
@click.option("--timeout", "timeout_s", type=float, default=2.0, show_default=True,
              help="Connection timeout, s.")
def calibrate_sensors(port, out_path, samples, base_path, timeout_s):
    """Zero the sensors: record N samples of the rig vented at rest and write the offsets.

    Vent the rig (no run active), let it come to rest on its retracted stops and touch
    nothing.  The device stays DISARMED throughout.
    """
    check_timeout_s(timeout_s, "--timeout", max_s=60.0)
    check_output_file(out_path, "--out")   # before the samples are collected
    if base_path is not None:
        read_input_text(base_path, "--calibration")
    backend = open_serial_backend(port, base_path, timeout_s=timeout_s, arm_on_command=False)
    try:
        backend.connect()
        counts = collect_rest_counts(backend, samples)
    except LinkLost as e:
        raise PncliError(str(e)) from None
    finally:
        backend.disconnect()
    cal = offsets_from_rest(counts, backend.calibration, source=str(out_path))
    ack = backend.device
    header = {"port": port, "samples": int(samples),
              "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
              "device_boot_id": int(ack.boot_id) if ack is not None else 0}
    save_calibration(cal, out_path, header)
    click.echo(f"wrote {out_path} from {samples} samples on {port}")
    click.echo("pot offsets (counts): " + " ".join(f"{x:.2f}" for x in cal.pot_offset))
    click.echo("pressure offsets (counts): " + " ".join(f"{x:.2f}" for x in cal.pressure_offset))
    click.echo(f"force offset (counts): {cal.force_offset:.2f}")


#: The commands to register on the main ``pncli`` group.
COMMANDS = (emulate, calibrate_sensors)
