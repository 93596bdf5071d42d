"""MCAP records of pncli runs: writing, reading, recovering, replaying in rerun.

- :class:`Recorder` writes one run (``pncli.recorder.writer``)
- :func:`open_record` reads one back (``pncli.recorder.reader``)
- :func:`recover` finalises a record whose writer died (``pncli.recorder.recover``)
- :data:`TOPICS` every topic, declared in ``pncli.recorder.topics``

See docs/record.md for the format.
"""

from pncli.recorder.reader import RecordReader, open_record
from pncli.recorder.recover import recover
from pncli.recorder.topics import TOPICS
from pncli.recorder.writer import Recorder

__all__ = ["Recorder", "open_record", "RecordReader", "recover", "TOPICS"]
