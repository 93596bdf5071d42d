"""Seeded fault injection for the emulator, and the log of every fault injected.

A :class:`FaultPlan` (from a TOML file or built in code) says which faults to inject:

- per-SAMPLE-frame probabilities (``[rates]``, from emulator tick ``start_tick`` on; at
  most one fault per frame, so every destroyed frame is exactly one lost sample):

  ``drop_frame``  the whole frame is not sent (a sequence gap, no decode error);
  ``drop_byte``   one byte inside the frame is removed;
  ``flip``        one bit of one byte inside the frame is inverted (never producing 0x00);
  ``insert``      one random non-zero byte is inserted inside the frame;
  ``truncate``    the frame is cut short (its closing delimiter is kept);
  ``garbage``     a burst of 1..32 random bytes (zeros included) is sent before the
                  frame, which itself is intact (decode errors, no lost sample).

- events at given emulator ticks (``[[events]]``, ``tick`` counted from the start of the
  emulator, across reboots): any of the kinds above, ``stall`` (nothing is transmitted
  for ``ticks`` ticks; the device keeps running, so its watchdog trips), ``reboot``
  (firmware reset: DISARMED, tick counter back to 0, new boot id), ``close`` (the
  port is closed: the pty disappears, a TCP client is disconnected) and
  ``drop_commands`` (every COMMAND received during ``ticks`` ticks is lost, while samples
  still flow: 3 or more trip the watchdog);
- ``[rx_rates] drop_command``: probability that a received COMMAND is lost;
- ``[drop_first]``: message name -> N, the first N frames of that message are lost, in
  whichever direction it travels (``ARM = 1``: the host's first ARM never arrives;
  ``STATUS = 2``: the device's first two STATUS answers are lost);
- ``[device] protocol_version`` / ``schema_hash``: what the device announces (a wrong
  value makes the host refuse it); ``refuse_arm``: a StatusCode name (``"NO_HANDSHAKE"``,
  ``"BAD_STATE"``) the device answers every ARM with, without arming.

Byte faults never touch the 0x00 delimiters, so each one corrupts exactly one frame.
Every fault is appended to :attr:`FaultInjector.log` as a :class:`FaultRecord`.

Example plan::

    seed = 7
    [rates]
    drop_frame = 0.01
    flip = 0.01
    [[events]]
    tick = 500
    kind = "stall"
    ticks = 10
    [device]
    schema_hash = 0xDEADBEEF
"""

from __future__ import annotations

import random
from dataclasses import asdict, dataclass, field
from pathlib import Path

from pncli.config.schema import load_toml
from pncli.errors import ConfigError
from pncli.protocol.messages import MsgType, StatusCode

__all__ = ["FRAME_FAULTS", "EVENT_KINDS", "FaultEvent", "FaultPlan", "FaultRecord", "FaultInjector",
           "load_fault_plan"]

#: Faults applied to one SAMPLE frame (order fixes how one random draw picks among them).
FRAME_FAULTS = ("drop_frame", "drop_byte", "flip", "insert", "truncate", "garbage")
#: Kinds allowed in ``[[events]]``.
EVENT_KINDS = FRAME_FAULTS + ("stall", "reboot", "close", "drop_commands")
#: Frame faults that destroy the frame (one lost sample each).
DESTRUCTIVE = ("drop_frame", "drop_byte", "flip", "insert", "truncate")


@dataclass(frozen=True)
class FaultEvent:
    """A fault at emulator tick ``tick`` (``ticks``: duration of a stall)."""

    tick: int
    kind: str
    ticks: int = 1


@dataclass(frozen=True)
class FaultPlan:
    """What to inject (see the module docstring); the default injects nothing."""

    seed: int = 0
    rates: dict = field(default_factory=dict)
    events: tuple = ()
    start_tick: int = 0
    drop_command: float = 0.0
    protocol_version: int | None = None
    schema_hash: int | None = None
    drop_first: dict = field(default_factory=dict)
    refuse_arm: str | None = None

    def __post_init__(self):
        for k, v in self.drop_first.items():
            if k not in MsgType.__members__:
                raise ConfigError(f"fault plan: drop_first: unknown message '{k}' "
                                  f"(known: {', '.join(MsgType.__members__)})")
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ConfigError(f"fault plan: drop_first.{k} = {v!r} is not a count >= 0")
        if self.refuse_arm is not None and (self.refuse_arm not in StatusCode.__members__
                                            or self.refuse_arm == "OK"):
            raise ConfigError(f"fault plan: refuse_arm = {self.refuse_arm!r}; allowed: "
                              + ", ".join(n for n in StatusCode.__members__ if n != "OK"))
        bad = set(self.rates) - set(FRAME_FAULTS)
        if bad:
            raise ConfigError(f"fault plan: unknown rate '{sorted(bad)[0]}' (known: {', '.join(FRAME_FAULTS)})")
        for k, v in self.rates.items():
            if not 0.0 <= float(v) <= 1.0:
                raise ConfigError(f"fault plan: rate '{k}' = {v} is not in [0, 1]")
        if sum(float(v) for v in self.rates.values()) > 1.0:
            raise ConfigError("fault plan: the frame fault rates add up to more than 1")
        if self.start_tick < 0:
            raise ConfigError(f"fault plan: start_tick = {self.start_tick} is negative")
        if not 0.0 <= self.drop_command <= 1.0:
            raise ConfigError(f"fault plan: drop_command = {self.drop_command} is not in [0, 1]")
        for e in self.events:
            if e.kind not in EVENT_KINDS:
                raise ConfigError(f"fault plan: unknown event kind '{e.kind}' (known: {', '.join(EVENT_KINDS)})")
            if e.tick < 0 or e.ticks < 1:
                raise ConfigError(f"fault plan: event {e.kind} needs tick >= 0 and ticks >= 1")

    @classmethod
    def from_dict(cls, doc: dict, where: str = "fault plan") -> "FaultPlan":
        """Build a plan from the TOML layout (see the module docstring)."""
        known = {"seed", "start_tick", "rates", "events", "rx_rates", "device", "drop_first"}
        bad = set(doc) - known
        if bad:
            raise ConfigError(f"{where}: unknown key '{sorted(bad)[0]}'")
        try:
            events = []
            for i, e in enumerate(doc.get("events", [])):
                extra = set(e) - {"tick", "kind", "ticks"}
                if extra:
                    raise ConfigError(f"{where}: events[{i}]: unknown key '{sorted(extra)[0]}'")
                events.append(FaultEvent(int(e["tick"]), str(e["kind"]), int(e.get("ticks", 1))))
            rx = dict(doc.get("rx_rates", {}))
            if set(rx) - {"drop_command"}:
                raise ConfigError(f"{where}: unknown rx_rates key '{sorted(set(rx) - {'drop_command'})[0]}'")
            dev = dict(doc.get("device", {}))
            if set(dev) - {"protocol_version", "schema_hash", "refuse_arm"}:
                raise ConfigError(f"{where}: unknown device key "
                                  f"'{sorted(set(dev) - {'protocol_version', 'schema_hash', 'refuse_arm'})[0]}'")
            return cls(seed=int(doc.get("seed", 0)), start_tick=int(doc.get("start_tick", 0)),
                       rates={k: float(v) for k, v in dict(doc.get("rates", {})).items()},
                       events=tuple(sorted(events, key=lambda e: e.tick)),
                       drop_command=float(rx.get("drop_command", 0.0)),
                       protocol_version=dev.get("protocol_version"), schema_hash=dev.get("schema_hash"),
                       drop_first=dict(doc.get("drop_first", {})), refuse_arm=dev.get("refuse_arm"))
        except ConfigError as e:
            if str(e).startswith(where):
                raise
            raise ConfigError(f"{where}: {str(e).removeprefix('fault plan: ')}") from None
        except (KeyError, TypeError, ValueError) as e:
            raise ConfigError(f"{where}: malformed ({type(e).__name__}: {e})") from None


def load_fault_plan(path: str | Path) -> FaultPlan:
    """Read a fault plan TOML file (one-line :class:`~pncli.errors.ConfigError` if malformed)."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{p}: fault plan not found")
    doc = load_toml(p)
    return FaultPlan.from_dict(doc, str(p))


@dataclass(frozen=True)
class FaultRecord:
    """One injected fault: emulator ``tick``, ``kind``, the SAMPLE ``seq`` hit (if any), detail."""

    tick: int
    kind: str
    seq: int | None = None
    detail: str = ""

    def as_dict(self) -> dict:
        return asdict(self)

    def line(self) -> str:
        seq = "" if self.seq is None else f" seq={self.seq}"
        return f"fault tick={self.tick} kind={self.kind}{seq}" + (f" {self.detail}" if self.detail else "")


class FaultInjector:
    """Applies a :class:`FaultPlan` deterministically (one ``random.Random(seed)``).

    Parameters
    ----------
    plan : FaultPlan
    on_fault : callable, optional
        Called with every :class:`FaultRecord` as it is logged (e.g. print to stderr).
    """

    def __init__(self, plan: FaultPlan | None = None, on_fault=None):
        self.plan = plan or FaultPlan()
        self.rng = random.Random(self.plan.seed)
        self.rx_rng = random.Random(self.plan.seed + 1)
        self.log: list[FaultRecord] = []
        self.on_fault = on_fault
        self._events: dict[int, list[FaultEvent]] = {}
        for e in self.plan.events:
            self._events.setdefault(e.tick, []).append(e)
        self._drop_left = dict(self.plan.drop_first)
        self._cum = []
        acc = 0.0
        for kind in FRAME_FAULTS:
            acc += float(self.plan.rates.get(kind, 0.0))
            self._cum.append((acc, kind))

    def record(self, tick: int, kind: str, seq: int | None = None, detail: str = "") -> FaultRecord:
        r = FaultRecord(tick, kind, seq, detail)
        self.log.append(r)
        if self.on_fault is not None:
            self.on_fault(r)
        return r

    def counts(self) -> dict:
        """Number of logged faults per kind."""
        out: dict[str, int] = {}
        for r in self.log:
            out[r.kind] = out.get(r.kind, 0) + 1
        return out

    def lost_seqs(self) -> list[int]:
        """SAMPLE seqs destroyed by a frame fault (what the host must count as lost)."""
        return [r.seq for r in self.log if r.kind in DESTRUCTIVE and r.seq is not None]

    def events_at(self, tick: int) -> list[FaultEvent]:
        """Events (stall, reboot, close, forced frame faults) scheduled at ``tick``."""
        return self._events.get(tick, [])

    def drop_command(self, tick: int, seq: int) -> bool:
        """Whether to lose a received COMMAND (logged as ``drop_command``)."""
        p = self.plan.drop_command
        if p > 0.0 and tick >= self.plan.start_tick and self.rx_rng.random() < p:
            self.record(tick, "drop_command", seq)
            return True
        return False

    def drop_first(self, msg, tick: int) -> bool:
        """Whether to lose ``msg`` (one of the first N of its type, ``[drop_first]``; logged)."""
        if not self._drop_left or not hasattr(msg, "TYPE"):
            return False
        name = type(msg).TYPE.name
        left = self._drop_left.get(name, 0)
        if left <= 0:
            return False
        self._drop_left[name] = left - 1
        self.record(tick, f"drop_{name.lower()}", msg.seq if name in ("SAMPLE", "COMMAND") else None,
                    f"request {msg.seq}" if name not in ("SAMPLE", "COMMAND") else "")
        return True

    def _pick(self) -> str | None:
        if not self._cum or self._cum[-1][0] <= 0.0:
            return None
        u = self.rng.random()
        for acc, kind in self._cum:
            if u < acc:
                return kind
        return None

    def mangle(self, frame: bytes, tick: int, seq: int, forced: str | None = None) -> bytes:
        """The bytes to transmit for the SAMPLE ``frame`` (``0x00 body 0x00``) of ``seq``."""
        kind = forced if forced is not None else (self._pick() if tick >= self.plan.start_tick else None)
        if kind is None:
            return frame
        rng = self.rng
        body = bytearray(frame[1:-1])
        n = len(body)
        if kind == "drop_frame":
            self.record(tick, kind, seq)
            return b""
        if kind == "garbage":
            burst = bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 32)))
            self.record(tick, kind, None, f"{len(burst)} bytes before seq {seq}")
            return b"\x00" + burst + frame
        if kind == "drop_byte":
            i = rng.randrange(n)
            del body[i]
            detail = f"byte {i}"
        elif kind == "flip":
            i = rng.randrange(n)
            bits = [b for b in range(8) if body[i] ^ (1 << b)]
            b = rng.choice(bits)
            body[i] ^= 1 << b
            detail = f"byte {i} bit {b}"
        elif kind == "insert":
            i = rng.randrange(n + 1)
            body.insert(i, rng.randint(1, 255))
            detail = f"at {i}"
        elif kind == "truncate":
            keep = rng.randrange(1, n)
            del body[keep:]
            detail = f"kept {keep} of {n} bytes"
        else:  # pragma: no cover - guarded by FaultPlan
            raise ValueError(kind)
        self.record(tick, kind, seq, detail)
        return b"\x00" + bytes(body) + b"\x00"
