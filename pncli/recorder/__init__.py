"""MCAP records of pncli runs: writing, reading, recovering, replaying in rerun.

- :class:`Recorder` writes one run (``pncli.recorder.writer``)
- :func:`open_record` reads one back (``pncli.recorder.reader``)
- :func:`recover` finalises a record whose writer died (``pncli.recorder.recover``)
- :data:`TOPICS` every topic, declared in ``pncli.recorder.topics``

The reading side (pandas) is imported on first use, so that writing a record does
not pay for it.  See docs/record.md for the format.
"""

from pncli.recorder.recover import recover  # binds the function over the submodule's name
from pncli.recorder.topics import TOPICS
from pncli.recorder.writer import Recorder

__all__ = ["Recorder", "open_record", "RecordReader", "recover", "TOPICS"]

_LAZY = {"open_record": "pncli.recorder.reader", "RecordReader": "pncli.recorder.reader"}


def __getattr__(name):
    if name in _LAZY:
        import importlib
        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
