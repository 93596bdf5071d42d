"""Link quality of a run on hardware: its metrics are part of the result, with checks.

A serial run reports, from :meth:`~pncli.backends.serial.SerialBackend.link_metrics`,
the commands the device did not apply when due, late commands, lost and duplicated
frames, reconnections and re-arms.  Their limits live in the experiment file's
``[checks]`` (``link_not_applied_pct``, ``link_late_pct``, ``link_frames_lost_pct``,
``link_duplicates_pct``, ``link_reconnects``, ``link_rearms``); a run whose commands
were not applied fails its checks.  A reconnection or a re-arm keeps the run going (and
its record whole) but, by default (limit 0), fails it: the rig was vented meanwhile.
"""

from __future__ import annotations

from pncli.experiments.base import Check, LinkChecks

__all__ = ["LINK_CHECKS", "link_checks"]

#: (check name, link metric, key in [checks] (:class:`~pncli.experiments.base.LinkChecks`));
#: every check is ``value <= limit``, the limits are the experiment file's.
LINK_CHECKS = (
    ("link.not_applied_pct", "not_applied_pct", "link_not_applied_pct"),
    ("link.late_pct", "late_pct", "link_late_pct"),
    ("link.frames_lost_pct", "frames_lost_pct", "link_frames_lost_pct"),
    ("link.duplicates_pct", "duplicates_pct", "link_duplicates_pct"),
    ("link.reconnects", "reconnects", "link_reconnects"),
    ("link.rearms", "rearms", "link_rearms"),
)


def link_checks(link: dict, thresholds: LinkChecks) -> list[Check]:
    """The link checks of a run from its link metrics and the experiment file's typed ``[checks]``."""
    return [Check(name, float(link[key]), float(getattr(thresholds, tkey)), "<=") for name, key, tkey in LINK_CHECKS]
