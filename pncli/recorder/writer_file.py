"""What keeps a record whole: signals held back while it is finalised, a failed write
noticed, and the file a crash leaves as it is.

Helpers of :class:`pncli.recorder.writer.Recorder` (docs/record.md, crash safety).
"""

from __future__ import annotations

import logging
import os
import re
import weakref
from pathlib import Path


__all__ = []

class _WriteFailureWatch(logging.Handler):
    """Notes a failed write of the MCAP writer on every live :class:`Recorder`.

    The Rust writer of ``foxglove-sdk`` does not raise from ``log``: a failed write
    (a full disk) is reported once through Python's ``logging`` (logger ``foxglove``),
    then every later message as ``AttemptedWriteAfterFailure``.  This handler turns the
    first report into :attr:`Recorder.write_failure` (which the tick loop checks) and
    keeps the thousands of repeats off the terminal; other warnings of the SDK go to
    stderr as one ``warning:`` line each.
    """

    def __init__(self):
        super().__init__(logging.WARNING)
        self.recorders: weakref.WeakSet = weakref.WeakSet()

    def emit(self, record) -> None:
        try:
            msg = record.getMessage()
        except Exception:  # noqa: BLE001 - a logging handler must not raise
            return
        if "McapError" not in msg and "MCAP error" not in msg:
            import sys
            print(f"warning: foxglove: {msg}", file=sys.stderr)
            return
        if "AttemptedWriteAfterFailure" in msg:
            why = "a write to the record failed"
        else:
            m = re.search(r"OSError\((\d+), '([^']*)'\)", msg)
            why = f"{m.group(2)} (errno {m.group(1)})" if m else msg.split(":", 1)[-1].strip()[:200]
        for rec in list(self.recorders):
            if rec.write_failure is None and not rec.finished:
                rec.write_failure = why


_WATCH = _WriteFailureWatch()
_FG_LOGGER = logging.getLogger("foxglove")
_FG_LOGGER.addHandler(_WATCH)
_FG_LOGGER.propagate = False


class _RecordFile:
    """The record's file: an unbuffered ``io.FileIO`` handed to the MCAP writer.

    :meth:`close` is what a crash does: nothing more reaches the file (its descriptor
    is pointed at ``/dev/null``), which keeps what was written so far; the MCAP writer
    may go on "writing" (e.g. a footer when it is garbage collected) into the void.
    """

    def __init__(self, path: Path):
        self.raw = open(path, "wb", buffering=0)  # noqa: SIM115 - closed by finish/close

    def fsync(self) -> None:
        os.fsync(self.raw.fileno())

    def close(self) -> None:
        """Stop the record where it is (no footer, no summary), as if the writer died."""
        if self.raw.closed:
            return
        null = os.open(os.devnull, os.O_WRONLY)
        try:
            os.dup2(null, self.raw.fileno())
        finally:
            os.close(null)

    def finalised(self) -> None:
        """Close the file after the MCAP writer finished it."""
        try:
            self.fsync()
        except OSError:
            pass
        self.raw.close()


