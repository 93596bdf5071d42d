"""Example frames for docs/protocol.md (checked by tests/test_codec.py).

``python -m pncli.protocol.examples`` prints the Markdown of the examples
section; every hex dump in the document must equal what the codec produces.
"""

from __future__ import annotations

from pncli.protocol.codec import encode, encode_payload
from pncli.protocol.crc import crc16_ccitt_false
from pncli.protocol.messages import (
    PROTOCOL_VERSION, SCHEMA_HASH, Arm, Command, DeviceState, Disarm, Fault, FaultFlag, Hello, HelloAck,
    Sample, Status, StatusCode,
)

__all__ = ["EXAMPLES", "hex_bytes", "render_markdown"]

#: (title, message) pairs shown in the protocol document.
EXAMPLES = (
    ("HELLO (host, request 1)", Hello(seq=1, version=PROTOCOL_VERSION, schema_hash=SCHEMA_HASH)),
    ("HELLO_ACK (emulator with the default rig)", HelloAck(
        seq=1, version=PROTOCOL_VERSION, schema_hash=SCHEMA_HASH, period_us=10000, watchdog_ticks=3, flags=0,
        state=int(DeviceState.DISARMED), boot_id=0x12345678, n_pot=6, n_pressure=6, n_force=1,
        pot_full_scale=65535, pressure_full_scale=65535, force_full_scale=0x7FFFFFFF, pot_zero=256,
        pot_lsb_m=3.66e-6, pressure_zero=1024, pressure_lsb_Pa=122.0, force_zero=0, force_lsb_N=0.01)),
    ("ARM (request 2)", Arm(seq=2)),
    ("STATUS answering the ARM", Status(seq=2, request_type=0x02, code=int(StatusCode.OK),
                                        state=int(DeviceState.ARMED), faults=0, rx_corrupt=0)),
    ("SAMPLE of tick 41", Sample(seq=41, t_us=410000, pot=(256, 1300, 2400, 3000, 4352, 257),
                                 pressure=(1024, 1843, 2662, 1100, 1024, 4300), force=-125, faults=0,
                                 applied_seq=40, state=int(DeviceState.ARMED))),
    ("COMMAND answering SAMPLE 41", Command(seq=41, duties=(0, 2500, 5000, 7500, 10000, 1234))),
    ("FAULT: watchdog trip at tick 45", Fault(seq=45, faults=int(FaultFlag.WATCHDOG),
                                             state=int(DeviceState.SAFE), cause=0)),
    ("DISARM (request 3)", Disarm(seq=3)),
)


def hex_bytes(data: bytes) -> str:
    """Space-separated lowercase hex, 16 bytes per line."""
    h = [f"{b:02x}" for b in data]
    return "\n".join(" ".join(h[i:i + 16]) for i in range(0, len(h), 16))


def render_markdown() -> str:
    """The examples section: payload, CRC and frame of every example."""
    out = []
    for title, msg in EXAMPLES:
        payload = encode_payload(msg)
        crc = crc16_ccitt_false(payload)
        frame = encode(msg)
        out.append(f"#### {title}\n\n`{msg!r}`\n\npayload ({len(payload)} bytes), CRC-16 0x{crc:04x}:\n\n"
                   f"```text\n{hex_bytes(payload)}\n```\n\nframe on the wire ({len(frame)} bytes):\n\n"
                   f"```text\n{hex_bytes(frame)}\n```\n")
    return "\n".join(out)


if __name__ == "__main__":  # pragma: no cover
    print(render_markdown())
