"""Opening the serial port: device paths and ``socket://host:port`` URLs, with clear errors.

:func:`open_port` wraps :func:`serial.serial_for_url` with ``exclusive=True`` (an
advisory ``flock`` on POSIX, so two hosts cannot drive one rig), a non-blocking read
timeout (the host waits with ``select`` on the file descriptor), low-latency mode where
the driver has it (FTDI-style ``ASYNC_LOW_LATENCY``; failure ignored) and
``TCP_NODELAY`` on sockets.  Every failure becomes a one-line
:class:`~pncli.errors.PncliError` naming the port and the problem.
"""

from __future__ import annotations

import contextlib
import errno
import socket

import serial
import serial.urlhandler.protocol_socket as _protocol_socket

from pncli.errors import PncliError

__all__ = ["open_port", "describe_open_error", "DEFAULT_BAUDRATE"]

#: Default UART rate: a 49-byte SAMPLE takes 0.49 ms at 1 Mbaud (ignored by USB CDC, pty, TCP).
DEFAULT_BAUDRATE = 1_000_000


def describe_open_error(exc: BaseException) -> str:
    """A short reason for a failed open (no such port, busy, permission, refused, ...)."""
    code = getattr(exc, "errno", None)
    text = str(exc)
    low = text.lower()
    if "exclusively lock" in low or code in (errno.EAGAIN, errno.EWOULDBLOCK, errno.EBUSY):
        return "port busy: another program has it open"
    if code == errno.ENOENT or "no such file" in low:
        return "no such port (check the path, e.g. ls /dev/serial/by-id/)"
    if code in (errno.EACCES, errno.EPERM) or "permission denied" in low:
        return "permission denied (is the user in the 'dialout' group?)"
    if "connection refused" in low:
        return "connection refused (is the emulator or bridge running?)"
    if "timed out" in low:
        return "connection timed out"
    if "inappropriate ioctl" in low or "could not configure port" in low:
        return "not a serial port"
    if code == errno.ENXIO:
        return "no device behind this port"
    return text.splitlines()[0] if text else type(exc).__name__


@contextlib.contextmanager
def _socket_connect_timeout(seconds: float):
    """pyserial's socket:// handler connects with a module-level 5 s timeout; bound it."""
    old = _protocol_socket.POLL_TIMEOUT
    _protocol_socket.POLL_TIMEOUT = max(0.05, float(seconds))
    try:
        yield
    finally:
        _protocol_socket.POLL_TIMEOUT = old


def _set_nodelay(ser) -> None:
    try:
        s = socket.fromfd(ser.fileno(), socket.AF_INET, socket.SOCK_STREAM)
    except (OSError, AttributeError):
        return
    try:
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    except OSError:
        pass
    finally:
        s.close()  # closes the duplicate only


def open_port(port: str, baudrate: int = DEFAULT_BAUDRATE, low_latency: bool = True,
              connect_timeout_s: float = 2.0, write_timeout_s: float = 0.1):
    """Open ``port`` for the rig protocol.

    Parameters
    ----------
    port : str
        A device path (``/dev/ttyACM0``, a pty slave such as ``/dev/pts/5``) or a
        pyserial URL (``socket://127.0.0.1:5760``).
    baudrate : int
        UART rate (irrelevant for USB CDC, pty and TCP).
    low_latency : bool
        Try to enable the driver's low-latency mode (ignored where unsupported).
    connect_timeout_s : float
        Bound of the TCP connect for ``socket://`` URLs.
    write_timeout_s : float
        A write blocked longer than this raises (the device stopped reading).

    Returns
    -------
    (serial.SerialBase, bool)
        The open port (read timeout 0: non-blocking) and whether low-latency mode is on.

    Raises
    ------
    PncliError
        ``"<port>: <reason>"``, e.g. no such port, port busy, permission denied.
    """
    if not isinstance(port, str) or not port.strip():
        raise PncliError("serial port: empty port name")
    try:
        with _socket_connect_timeout(connect_timeout_s):
            ser = serial.serial_for_url(port, baudrate=baudrate, timeout=0, write_timeout=write_timeout_s,
                                        exclusive=True)
    except (serial.SerialException, OSError) as e:
        raise PncliError(f"{port}: {describe_open_error(e)}") from None
    except ValueError as e:
        raise PncliError(f"{port}: bad port setting: {e}") from None
    ll = False
    if low_latency and hasattr(ser, "set_low_latency_mode"):
        try:
            ser.set_low_latency_mode(True)
            ll = True
        except (ValueError, OSError, NotImplementedError, AttributeError):
            ll = False
    if port.startswith("socket://"):
        _set_nodelay(ser)
    return ser, ll
