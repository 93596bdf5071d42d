"""The per-tick writer of a record: several messages of one time encoded and logged in one call.

:func:`tick_writer` generates ``write(t_s, *values)`` from the messages' codecs
(:class:`~pncli.recorder.wire.FlatCodec`, :class:`~pncli.recorder.wire.PoseCodec`): the
session's one recorder call per tick (:meth:`pncli.recorder.Recorder.tick_writer`).
"""

from __future__ import annotations

from pncli.recorder.wire import _exec

__all__ = ["tick_writer", "TIME_CHECK_LINES"]


#: The first lines of a generated ``write(t_s, ...)``: the device time checked once
#: (``_T_MAX``, ``_bad_time`` in its globals); also :mod:`pncli.recorder.batch`'s.
TIME_CHECK_LINES = ("    try:",
                    "        _ok = 0.0 <= t_s < _T_MAX",
                    "    except TypeError:",
                    "        _ok = False",
                    "    if not _ok:",
                    "        _bad_time(t_s)")


def tick_writer(parts, last: list, origin_ns: int = 0):
    """Generate ``write(t_s, *values)``: several messages of one time in one call.

    Parameters
    ----------
    parts : sequence of (str, FlatCodec or PoseCodec, tuple of str, list, callable)
        Per message: its topic (for error messages), its codec, the names of the fields
        its values give, in that order (the others keep their default), its channel's
        ``slot``, ``[message count, log function or None]``, and ``open_channel()``,
        which creates the channel (at its first message) and returns its log function.
    last : list
        ``last[0]`` is kept at the largest log time so far, ns.
    origin_ns : int
        Log time of device time 0, ns (the record's wall-clock start): a message of
        device time ``t_s`` is logged at ``origin_ns + round(t_s * 1e9)``.

    Returns
    -------
    function
        ``write(t_s, *values)``, one value per part: the tuple of its fields' values, or
        None to log nothing on that topic this time.  ``t_s`` is checked once and
        stored in every message.  Every message is encoded before any is handed over
        (a bad value logs nothing of the call and raises ``ValueError`` naming the
        topic); each is then counted (``slot[0]``) and handed to its channel,
        ``log(data, log_time_ns)``, with no call in between (a ``KeyboardInterrupt``
        is raised only after a call returns, so it cannot fall between the count and
        the write).

    Raises
    ------
    ValueError
        A name that is not a field of its message.
    """
    encoding, logging, env = [], [], {"_last": last, "_origin": int(origin_ns)}
    for i, (topic, codec, names, slot, open_channel) in enumerate(parts):
        unknown = [n for n in names if n not in codec.fields]
        if unknown:
            raise ValueError(f"{topic}: no field {', '.join(unknown)} "
                             f"(fields: {', '.join(codec.fields)})")
        encoding += _encoding_code(i, topic, codec, names)
        logging += _logging_code(i)
        env.update(codec.globals(f"m{i}_"), **{f"_slot{i}": slot, f"_open{i}": open_channel})
    source = "\n".join([f"def write(t_s, {', '.join(f'm{i}' for i in range(len(parts)))}):",
                        *TIME_CHECK_LINES,
                        "    _ns = _origin + round(t_s * 1e9)",
                        *encoding, *logging]) + "\n"
    return _exec(source, env)["write"]


def _encoding_code(i: int, topic: str, codec, names: tuple) -> list[str]:
    """Code of :func:`tick_writer` setting ``_m<i>_data`` from the tuple ``m<i>``."""
    m, p = f"m{i}", f"m{i}_"
    unpack = f"{''.join(p + n + ', ' for n in names)}= {m}" if names else f"() = {m}"
    return [f"    if {m} is not None:",
            "        try:",
            f"            {unpack}",
            *(f"            {p}{n} = {d}" for n, d in codec.defaults.items() if n not in names),
            *("        " + x for x in codec.lines(p)),
            "        except _ERRORS as _e:",
            f"            raise ValueError({topic + ': '!r} + str(_e)) from None"]


def _logging_code(i: int) -> list[str]:
    """Code of :func:`tick_writer` handing ``_m<i>_data`` to its channel."""
    return [f"    if m{i} is not None:",
            f"        _log = _slot{i}[1] or _open{i}()",
            "        if _ns > _last[0]:",
            "            _last[0] = _ns",
            f"        _slot{i}[0] += 1",
            f"        _log(_m{i}_data, _ns)"]
