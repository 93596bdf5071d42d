"""Byte transports of the emulator: a pseudo-terminal and a loopback TCP server.

Both behave like a UART seen from the device: writes never block (bytes that cannot be
queued are dropped and counted, as a real UART drops what nobody reads), reads return
whatever has arrived.  The host opens :attr:`Transport.url` with pyserial.  Both tell
when the host goes away (:meth:`Transport.take_hangup`: a pty hang-up, a TCP close), as
a USB CDC device sees DTR drop; the emulator then disarms (docs/protocol.md section 6).
"""

from __future__ import annotations

import abc
import errno
import os
import select
import socket
import time
import tty

__all__ = ["Transport", "TransportClosed", "PtyTransport", "TcpTransport", "parse_host_port"]


class TransportClosed(RuntimeError):
    """The transport was closed (by fault injection or by :meth:`Transport.close`)."""


class Transport(abc.ABC):
    """A bidirectional byte pipe to one host.

    Attributes
    ----------
    url : str
        What the host passes to ``serial_for_url`` (a pty path or ``socket://h:p``).
    tx_bytes, tx_dropped, rx_bytes : int
        Bytes written, dropped (no room / no peer), read.
    hangups : int
        Times a connected host went away.
    """

    url: str = ""

    def __init__(self):
        self.tx_bytes = 0
        self.tx_dropped = 0
        self.rx_bytes = 0
        self.hangups = 0
        self._hangups_taken = 0
        self.closed = False

    @property
    def hangup_pending(self) -> bool:
        """A host went away and :meth:`take_hangup` has not been called since."""
        return self.hangups != self._hangups_taken

    def take_hangup(self) -> bool:
        """True once per host that went away since the last call."""
        if self.hangups != self._hangups_taken:
            self._hangups_taken = self.hangups
            return True
        return False

    @abc.abstractmethod
    def wait_readable(self, timeout: float) -> bool:
        """Wait up to ``timeout`` s for incoming bytes."""

    @abc.abstractmethod
    def read(self) -> bytes:
        """Bytes available now (``b""`` if none); never blocks."""

    @abc.abstractmethod
    def write(self, data: bytes) -> int:
        """Queue ``data``; return the bytes accepted (the rest is dropped)."""

    @abc.abstractmethod
    def close(self) -> None:
        """Release the transport (the port disappears)."""

    def disconnect_peer(self) -> None:
        """Drop the current host connection (default: close the transport)."""
        self.close()

    def stats(self) -> dict:
        return {"tx_bytes": self.tx_bytes, "tx_dropped": self.tx_dropped, "rx_bytes": self.rx_bytes,
                "hangups": self.hangups}

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


class PtyTransport(Transport):
    """A pseudo-terminal: the emulator holds the master, the host opens the slave path.

    The slave is put in raw mode at once (no echo, no line discipline; the setting
    stays with the pty) and closed again, so that the master sees a hang-up
    (``POLLHUP``) whenever no host has the slave open: that is how the emulator knows
    its host went away.  Bytes written meanwhile wait in the pty (the host flushes them
    when it connects) or are dropped when it is full.
    """

    def __init__(self):
        super().__init__()
        self.master, slave = os.openpty()
        tty.setraw(slave)
        self.url = os.ttyname(slave)
        os.close(slave)
        os.set_blocking(self.master, False)
        self._poll = select.poll()
        self._poll.register(self.master, select.POLLIN | select.POLLHUP)
        self._peer = False

    def fileno(self) -> int:
        return self.master

    def wait_readable(self, timeout: float) -> bool:
        if self.closed:
            raise TransportClosed(self.url)
        t0 = time.perf_counter()
        # select has microsecond resolution (poll only milliseconds: the device clock would
        # lag); a hang-up also makes the master readable, and poll(0) tells the two apart
        r, _, _ = select.select([self.master], [], [], max(0.0, timeout))
        if not r:
            self._peer = True               # a host has the slave open (no hang-up)
            return False
        ev = self._poll.poll(0)
        mask = ev[0][1] if ev else 0
        if mask & select.POLLIN:
            self._peer = True
            return True
        if mask & select.POLLHUP:
            if self._peer:
                self._peer = False
                self.hangups += 1
            # no host: the hang-up is reported at once; wait out the timeout anyway
            time.sleep(max(0.0, timeout - (time.perf_counter() - t0)))
        return False

    def read(self) -> bytes:
        if self.closed:
            raise TransportClosed(self.url)
        try:
            data = os.read(self.master, 65536)
        except BlockingIOError:
            return b""
        except OSError as e:
            if e.errno == errno.EIO:
                return b""
            raise
        self.rx_bytes += len(data)
        return data

    def write(self, data: bytes) -> int:
        if self.closed or not data:
            return 0
        try:
            n = os.write(self.master, data)
        except (BlockingIOError, InterruptedError):
            n = 0
        except OSError:
            n = 0
        self.tx_bytes += n
        self.tx_dropped += len(data) - n
        return n

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        try:
            os.close(self.master)
        except OSError:
            pass


def parse_host_port(text: str) -> tuple[str, int]:
    """``"HOST:PORT"`` -> ``(host, port)`` (``ValueError`` if malformed)."""
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit() or not 0 <= int(port) < 65536:
        raise ValueError(f"expected HOST:PORT, got {text!r}")
    return host or "127.0.0.1", int(port)


class TcpTransport(Transport):
    """A TCP server accepting one host at a time (``socket://HOST:PORT`` for pyserial).

    A second client is refused (connection closed at once) while one is connected;
    when the client leaves, the server waits for the next.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 0):
        super().__init__()
        self._srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._srv.bind((host, port))
        self._srv.listen(2)
        self._srv.setblocking(False)
        self.host, self.port = self._srv.getsockname()[:2]
        self.url = f"socket://{self.host}:{self.port}"
        self._cli: socket.socket | None = None
        self.clients_accepted = 0
        self.clients_refused = 0

    @property
    def connected(self) -> bool:
        return self._cli is not None

    def _accept(self) -> None:
        try:
            c, _ = self._srv.accept()
        except (BlockingIOError, InterruptedError):
            return
        if self._cli is not None:
            self.clients_refused += 1
            c.close()
            return
        c.setblocking(False)
        c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._cli = c
        self.clients_accepted += 1

    def wait_readable(self, timeout: float) -> bool:
        if self.closed:
            raise TransportClosed(self.url)
        fds = [self._srv] + ([self._cli] if self._cli is not None else [])
        r, _, _ = select.select(fds, [], [], max(0.0, timeout))
        if self._srv in r:
            self._accept()
        return self._cli is not None and self._cli in r

    def read(self) -> bytes:
        if self.closed:
            raise TransportClosed(self.url)
        if self._cli is None:
            return b""
        try:
            data = self._cli.recv(65536)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError:
            data = b""
        if not data:
            self.disconnect_peer()
            return b""
        self.rx_bytes += len(data)
        return data

    def write(self, data: bytes) -> int:
        if self.closed or not data:
            return 0
        n = 0
        if self._cli is not None:
            try:
                n = self._cli.send(data)
            except (BlockingIOError, InterruptedError):
                n = 0
            except OSError:
                n = 0
                self.disconnect_peer()
        self.tx_bytes += n
        self.tx_dropped += len(data) - n
        return n

    def disconnect_peer(self) -> None:
        if self._cli is not None:
            try:
                self._cli.close()
            except OSError:
                pass
            self._cli = None
            self.hangups += 1

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        self.disconnect_peer()
        self._srv.close()
