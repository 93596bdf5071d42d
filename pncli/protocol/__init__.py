"""The rig's wire protocol (docs/protocol.md) and what both ends of the link share.

The serial host (:mod:`pncli.backends.serial`) and the emulated device
(:mod:`pncli.emulator`) both build on this package, so neither imports the other.

Modules: :mod:`.crc`, :mod:`.cobs` (framing primitives), :mod:`.messages` (layouts,
schema hash: the one source of truth), :mod:`.codec` (frames and the stream decoder),
:mod:`.gen_c` (the C header of the layouts for the firmware), :mod:`.examples` (the
document's example frames), :mod:`.calibration` (the sensor counts of a SAMPLE -> SI),
:mod:`.stats` (timing of a link end), :mod:`.rt` (real-time scheduling of a link end).
"""
