"""What the serial backend reports of its link: the armed run's link quality, timing, counters.

:class:`LinkMetrics` is the reporting half of
:class:`~pncli.backends.serial.host.SerialBackend` (its state is the backend's); the
run's summary shows :meth:`LinkMetrics.link_metrics` under ``link`` and the ``link.*``
checks read it.
"""

from __future__ import annotations

__all__ = ["LinkMetrics"]


class LinkMetrics:
    """Reporting of :class:`~pncli.backends.serial.host.SerialBackend` (a mixin: no state of its own)."""

    def link_metrics(self) -> dict:
        """Link quality of the armed run (from the first confirmed ARM on), JSON-ready.

        ``ticks`` device ticks spanned; ``commands`` sent; ``not_applied`` commands the
        device reported it did not apply when due (``applied_seq``, section 7.1: late,
        lost, or sent while not armed), ``unverified`` those whose tick's sample was lost;
        ``late`` commands written more than one period after their sample (a real-time
        device only: a lock-step one waits for the command); ``frames_lost``
        (sequence gaps), ``duplicates``, ``reconnects``, ``rearms``, ``watchdog_trips``;
        and the percentages the checks use.
        """
        n = {k: v - self._run_base.get(k, 0) for k, v in self.counters().items()}
        ticks = 0 if self._run_first_seq is None or self._last_seq is None else self._last_seq - self._run_first_seq + 1
        cmds = n["commands_run"]
        pct = (lambda a, b: 100.0 * a / b if b else 0.0)
        return {"ticks": ticks, "commands": cmds, "not_applied": n["commands_not_applied"],
                "unverified": n["commands_unverified"], "late": n["late_commands"],
                "frames_lost": n["frames_lost"], "duplicates": n["duplicates"], "reconnects": n["reconnects"],
                "rearms": n["rearms"], "watchdog_trips": n["watchdog_trips"],
                "retransmissions": n["retransmissions"],
                "not_applied_pct": pct(n["commands_not_applied"], cmds), "late_pct": pct(n["late_commands"], cmds),
                "frames_lost_pct": pct(n["frames_lost"], ticks), "duplicates_pct": pct(n["duplicates"], ticks),
                "armed": bool(self._in_run)}

    def timing(self) -> dict:
        """Timing and link statistics for the run summary (flat, JSON-ready).

        Keys: ``latency_median_ms``, ``latency_p99_ms``, ``latency_max_ms`` (sample read to
        command written), ``late_commands`` (latency above one period),
        ``deadline_misses`` (samples of the armed run whose ``applied_seq`` is not the
        command answering the previous sample, whatever the state), ``commands_not_applied``,
        ``frames_lost`` (sequence gaps), ``frames_corrupt``, ``samples_stale`` (older
        queued samples dropped), ``sample_interval_max_ms``, counters of samples,
        commands, duplicates, requests, retransmissions, re-arms, reconnects and reboots,
        and ``disarmed_on_exit`` (the device confirmed the final DISARM).
        """
        lat = self._latency.summary_ms()
        iv = self._intervals.summary_ms()
        errors = dict(self._errors_before)
        for k, v in self._decoder.errors.items():
            errors[k] = errors.get(k, 0) + v
        out = {
            "latency_median_ms": lat["median"], "latency_p99_ms": lat["p99"], "latency_max_ms": lat["max"],
            "latency_n": lat["n"],
            "frames_ok": self._ok_before + self._decoder.frames_ok,
            "frames_corrupt": self._corrupt_before + self._decoder.frames_corrupt,
            "decode_errors": errors,
            "sample_interval_median_ms": iv["median"], "sample_interval_max_ms": iv["max"],
            "disarmed_on_exit": self.disarmed_on_exit,
        }
        out.update(self.counters())
        return out

    def counters(self) -> dict:
        """Every counter of the backend since it was created (across reconnects)."""
        return dict(self._n, commands_not_applied=self._ledger.not_applied,
                    commands_unverified=self._ledger.unverified)
