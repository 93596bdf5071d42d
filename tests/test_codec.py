"""Codec of the rig protocol: CRCs, COBS, message layouts, stream decoding, fuzzing."""

from __future__ import annotations

import dataclasses
import random
import re
import struct
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pncli.protocol import examples
from pncli.protocol.cobs import CobsError, cobs_decode, cobs_encode
from pncli.protocol.codec import (
    MAX_FRAME_BYTES, BadCobs, BadCrc, BadLength, DecodeError, EncodeError, FrameTooLong, StreamDecoder,
    UnknownType, decode_frame, encode, encode_payload,
)
from pncli.protocol.crc import crc16_ccitt_false, crc16_ccitt_false_reference, crc32
from pncli.protocol.messages import (
    MESSAGE_TYPES, SCHEMA_HASH, SCHEMA_TEXT, Field, Message, Sample, schema_hash, schema_text,
)

DOC = Path(__file__).resolve().parents[1] / "docs" / "protocol.md"

_RANGES = {"u8": (0, 0xFF), "u16": (0, 0xFFFF), "u32": (0, 0xFFFFFFFF), "i32": (-(2 ** 31), 2 ** 31 - 1)}


def _value(f: Field):
    if f.kind == "f32":
        one = st.floats(width=32, allow_nan=False, allow_infinity=False)
    else:
        one = st.integers(*_RANGES[f.kind])
    return one if f.count == 1 else st.tuples(*[one] * f.count)


def _message(cls):
    kw = {"seq": st.integers(0, 0xFFFFFFFF)}
    kw.update({f.name: _value(f) for f in cls.LAYOUT})
    return st.builds(cls, **kw)


messages = st.one_of(*[_message(cls) for cls in MESSAGE_TYPES.values()])


def _sample(seq=41):
    return Sample(seq=seq, t_us=seq * 10000, pot=(256, 1300, 2400, 3000, 4352, 257),
                  pressure=(1024, 1843, 2662, 1100, 1024, 4300), force=-125, faults=0, applied_seq=seq - 1,
                  state=1)


# -- checksums ------------------------------------------------------------------------------------
def test_crc_check_values():
    assert crc16_ccitt_false(b"123456789") == 0x29B1
    assert crc16_ccitt_false_reference(b"123456789") == 0x29B1
    assert crc32(b"123456789") == 0xCBF43926


@given(st.binary(max_size=300))
def test_crc16_matches_bitwise_definition(data):
    assert crc16_ccitt_false(data) == crc16_ccitt_false_reference(data)


# -- COBS --------------------------------------------------------------------------------------------
@given(st.binary(max_size=1200))
def test_cobs_round_trip_and_no_zero(data):
    enc = cobs_encode(data)
    assert 0 not in enc
    assert len(enc) <= len(data) + 1 + len(data) // 254
    assert cobs_decode(enc) == data


@pytest.mark.parametrize("data", [b"", b"\x00", b"\x00\x00", b"\x11\x22\x00\x33", bytes(range(1, 255)),
                                  bytes(range(1, 256)) * 2])
def test_cobs_edge_cases(data):
    assert cobs_decode(cobs_encode(data)) == data


def test_cobs_known_vectors():
    assert cobs_encode(b"\x00") == b"\x01\x01"
    assert cobs_encode(b"\x11\x22\x00\x33") == b"\x03\x11\x22\x02\x33"
    assert cobs_encode(b"\x11\x00\x00\x00") == b"\x02\x11\x01\x01\x01"


@given(st.binary(max_size=300))
def test_cobs_decode_garbage_raises_only_cobs_error(data):
    try:
        cobs_decode(data)
    except CobsError:
        pass


# -- messages --------------------------------------------------------------------------------------
@settings(max_examples=300)
@given(messages)
def test_message_round_trip(msg):
    frame = encode(msg)
    assert frame[0] == 0 and frame[-1] == 0 and 0 not in frame[1:-1]
    assert decode_frame(frame[1:-1]) == msg


@given(st.lists(messages, max_size=12), st.lists(st.integers(0, 2000), max_size=20), st.binary(max_size=40))
def test_stream_decoder_any_chunking(msgs, cuts, prefix):
    # a prefix without delimiter is the tail of a frame the host joined in the middle of
    stream = prefix.replace(b"\x00", b"\x01") + b"".join(encode(m) for m in msgs)
    points = sorted({c % (len(stream) + 1) for c in cuts})
    chunks = [stream[a:b] for a, b in zip([0] + points, points + [len(stream)])]
    dec = StreamDecoder()
    out = []
    for c in chunks:
        out += dec.feed(c)
    assert out == msgs
    assert dec.frames_ok == len(msgs) and dec.frames_corrupt == 0


@settings(max_examples=400)
@given(st.binary(max_size=2000), st.integers(1, 64))
def test_stream_decoder_never_raises_on_garbage(data, chunk):
    dec = StreamDecoder()
    out = []
    for i in range(0, len(data), chunk):
        out += dec.feed(data[i:i + chunk])
    assert all(isinstance(x, (Message, DecodeError)) for x in out)
    assert dec.frames_ok + dec.frames_corrupt == len(out)
    assert sum(dec.errors.values()) == dec.frames_corrupt


@given(st.binary(max_size=400))
def test_decode_frame_never_raises(data):
    r = decode_frame(data)
    assert isinstance(r, (Message, DecodeError))


def test_every_single_bit_flip_is_rejected():
    frame = encode(_sample())
    body = frame[1:-1]
    rejected = 0
    for i in range(len(body)):
        for b in range(8):
            bad = bytearray(body)
            bad[i] ^= 1 << b
            dec = StreamDecoder()
            out = dec.feed(b"\x00" + bytes(bad) + b"\x00")
            assert not any(isinstance(x, Message) for x in out), (i, b)
            rejected += 1
    assert rejected == 8 * len(body)


def test_random_corruption_never_accepted_as_another_message():
    rng = random.Random(1)
    frames = [encode(_sample(seq)) for seq in range(1, 3001)]
    accepted_wrong = 0
    for f in frames:
        bad = bytearray(f)
        for _ in range(rng.randint(1, 4)):
            bad[rng.randrange(1, len(bad) - 1)] ^= 1 << rng.randrange(8)
        for item in StreamDecoder().feed(bytes(bad)):
            if isinstance(item, Message) and item != decode_frame(f[1:-1]):
                accepted_wrong += 1
    assert accepted_wrong == 0


def _frame_of(data: bytes) -> bytes:
    return cobs_encode(data)


def test_typed_errors():
    good = encode_payload(_sample())
    crc = struct.pack("<H", crc16_ccitt_false(good))
    assert isinstance(decode_frame(b"\x05\x11"), BadCobs)
    assert isinstance(decode_frame(_frame_of(good + bytes([crc[0] ^ 1, crc[1]]))), BadCrc)
    short = good[:3]
    r = decode_frame(_frame_of(short + struct.pack("<H", crc16_ccitt_false(short))))
    assert isinstance(r, BadLength)
    cut = good[:-1]
    r = decode_frame(_frame_of(cut + struct.pack("<H", crc16_ccitt_false(cut))))
    assert isinstance(r, BadLength) and r.msg_type == 0x82 and r.payload == cut
    unk = b"\x55" + good[1:]
    r = decode_frame(_frame_of(unk + struct.pack("<H", crc16_ccitt_false(unk))))
    assert isinstance(r, UnknownType) and r.msg_type == 0x55
    dec = StreamDecoder()
    out = dec.feed(b"\x00" + b"\x07" * (MAX_FRAME_BYTES + 50) + b"\x00" + encode(_sample()))
    assert isinstance(out[0], FrameTooLong) and out[1] == _sample()
    assert dec.errors == {"too_long": 1}
    for e in (BadCobs, BadCrc, BadLength, FrameTooLong, UnknownType):
        assert issubclass(e, DecodeError)


def test_decoder_skips_partial_frame_at_start_and_ignores_empty_frames():
    f = encode(_sample())
    dec = StreamDecoder()
    out = dec.feed(f[10:] + b"\x00\x00" + f)
    assert out == [_sample()]
    assert dec.bytes_skipped == len(f[10:]) - 1 and dec.frames_corrupt == 0


def test_encode_rejects_out_of_range_fields():
    with pytest.raises(EncodeError):
        encode(dataclasses.replace(_sample(), force=2 ** 31))
    with pytest.raises(EncodeError):
        encode(dataclasses.replace(_sample(), pot=(1, 2, 3)))


# -- schema hash -----------------------------------------------------------------------------------
def test_schema_hash_is_crc32_of_schema_text():
    assert SCHEMA_HASH == crc32(SCHEMA_TEXT.encode("ascii")) == schema_hash()


def test_schema_hash_changes_with_any_layout_change():
    base = schema_hash(schema_text())
    cls = MESSAGE_TYPES[0x82]

    def variant(layout):
        fake = type("FakeSample", (), {"TYPE": cls.TYPE, "DIRECTION": cls.DIRECTION, "LAYOUT": layout})
        return schema_hash(schema_text({**MESSAGE_TYPES, 0x82: fake}))

    lay = list(cls.LAYOUT)
    changed = [
        lay[:3] + [Field("force", "i16")] + lay[4:],                      # type
        lay[:1] + [Field("pot", "u16", 5)] + lay[2:],                     # count
        [lay[1], lay[0]] + lay[2:],                                       # order
        lay + [Field("extra", "u8")],                                     # new field
        [Field("time_us", "u32")] + lay[1:],                              # name
    ]
    hashes = {variant(tuple(v)) for v in changed}
    assert base not in hashes and len(hashes) == len(changed)


# -- the protocol document ----------------------------------------------------------------------------
def test_protocol_doc_examples_match_codec():
    text = DOC.read_text(encoding="utf-8")
    for title, msg in examples.EXAMPLES:
        frame = examples.hex_bytes(encode(msg))
        payload = examples.hex_bytes(encode_payload(msg))
        assert frame in text, f"docs/protocol.md: frame of '{title}' is stale"
        assert payload in text, f"docs/protocol.md: payload of '{title}' is stale"


def test_protocol_doc_states_schema_text_and_hash():
    text = DOC.read_text(encoding="utf-8")
    assert f"0x{SCHEMA_HASH:08x}" in text.lower()
    assert SCHEMA_TEXT.strip() in text
    sizes = {m.group(1): int(m.group(2)) for m in re.finditer(r"\|\s*`?(\w+)`?\s*\|\s*0x[0-9A-Fa-f]{2}\s*\|"
                                                             r"[^|]*\|\s*(\d+)\s*\|", text)}
    for cls in MESSAGE_TYPES.values():
        assert sizes.get(cls.TYPE.name) == cls.STRUCT.size, cls.TYPE.name
