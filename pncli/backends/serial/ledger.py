"""The fate of each command of a run, from the ``applied_seq`` of the samples (protocol section 7.1).

The COMMAND answering SAMPLE ``c`` is due at tick ``c + 1``: SAMPLE ``c + 1`` reports
``applied_seq = c`` if the device applied it.  When that sample is lost, a later one
still decides when it shows an *older* command (``c`` was never latched: seq never goes
back); if it shows a newer one, ``c`` may have driven the valves during the lost tick
and is counted as unverified.
"""

from __future__ import annotations

__all__ = ["CommandLedger"]


class CommandLedger:
    """Commands sent, and how many the device did not apply when due.

    Attributes
    ----------
    not_applied : int
        Commands the device reported it did not apply when due (late, lost, or sent while
        it was not armed).
    unverified : int
        Commands whose tick's sample was lost and that were superseded since, or that
        were outstanding when the link was lost.
    """

    def __init__(self):
        self.pending: set[int] = set()
        self.not_applied = 0
        self.unverified = 0

    def sent(self, seq: int) -> None:
        """A command answering sample ``seq`` was written."""
        self.pending.add(int(seq))

    def sample(self, seq: int, applied_seq: int) -> None:
        """Settle the commands due by tick ``seq`` from that sample's ``applied_seq`` (-1: none)."""
        if not self.pending:
            return
        for c in sorted(self.pending):
            if c + 1 > seq:
                break                          # not due yet
            self.pending.discard(c)
            if applied_seq == c:
                continue                       # applied
            if c + 1 == seq or applied_seq < c:
                self.not_applied += 1          # due at this tick, or never latched
            else:
                self.unverified += 1           # its tick's sample was lost; superseded since

    def abandon(self) -> None:
        """The link was lost: the outstanding commands cannot be settled any more."""
        self.unverified += len(self.pending)
        self.pending.clear()
