"""Checks of the command line's inputs and outputs, made before anything is created.

Every ``pncli`` command calls these before it creates a run folder, starts a Dask
cluster or opens a device, so that bad input ends with one ``error:`` line, exit code 2
and nothing left behind (README, "Exit codes").  Each function raises
:class:`~pncli.errors.PncliError` naming the value and what is allowed.

Output folders are *owned* by one run: :func:`claim_run_dir` creates the folder and
holds an advisory lock (``fcntl.flock`` on ``.pncli.lock``) for as long as the run
lives; a second run given the same ``--out`` is refused, as is a folder that already
holds a run (unless ``--force``).
"""

from __future__ import annotations

import datetime as _dt
import errno
import fcntl
import json
import math
import os
from pathlib import Path
from urllib.parse import urlsplit

from pncli.errors import PncliError

__all__ = ["LOCK_NAME", "RUN_MARKERS", "check_output_dir", "check_output_file", "read_input_text",
           "check_timeout_s", "check_scheduler_url", "claim_run_dir", "claim_new_dir", "RunDirLock",
           "holds_run", "live_lock_pid", "atomic_write_text", "SEED_MAX", "check_figure_dir", "make_dir",
           "is_disk_full"]

#: The lock file of a run folder (held with ``flock`` while the run lives).
LOCK_NAME = ".pncli.lock"
#: Files whose presence marks a folder as holding a run (or a sweep, or ``run all``).
RUN_MARKERS = ("record.mcap", "summary.json", "sweep.json", "report.md")
#: Largest seed numpy's generators accept from pncli (32 bits).
SEED_MAX = 2 ** 32 - 1


def _oserror_text(exc: OSError) -> str:
    return exc.strerror or str(exc)


def _first_existing(path: Path) -> Path:
    p = Path(os.path.abspath(path))
    while not p.exists():
        if p.parent == p:
            break
        p = p.parent
    return p


def _writable_dir(d: Path, what: str, target: Path) -> None:
    """``d`` (an existing path) must be a folder this process may create files in."""
    if not d.is_dir():
        raise PncliError(f"{what} {target}: {d} is not a folder")
    try:
        ro = bool(os.statvfs(d).f_flag & os.ST_RDONLY)
    except OSError:
        ro = False
    if ro:
        raise PncliError(f"{what} {target}: {d} is on a read-only file system")
    if not os.access(d, os.W_OK | os.X_OK):
        raise PncliError(f"{what} {target}: no permission to write in {d}")


def live_lock_pid(folder: Path) -> int | None:
    """The pid written in ``folder``'s lock file if a live process holds the lock, else None."""
    lock = Path(folder) / LOCK_NAME
    try:
        fd = os.open(lock, os.O_RDONLY)
    except OSError:
        return None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except OSError:
            try:
                return int(os.read(fd, 32).decode().strip() or 0)
            except ValueError:
                return 0
        fcntl.flock(fd, fcntl.LOCK_UN)
        return None
    finally:
        os.close(fd)


def holds_run(folder: Path) -> str | None:
    """The marker file that shows ``folder`` holds a run (record, summary, ...), or None."""
    for name in RUN_MARKERS:
        if (Path(folder) / name).exists():
            return name
    return None


def check_output_dir(path, what: str = "--out", force: bool = False, resume_marker: str | None = None) -> Path:
    """Refuse an output folder that cannot be created or written, or that another run owns.

    Parameters
    ----------
    path : str or Path
    what : str
        The option's name, for the message.
    force : bool
        Accept a folder that holds a finished run (it is replaced); a folder locked by a
        live run is refused whatever ``force`` says.
    resume_marker : str, optional
        A marker file that is allowed (``sweep.json``: a sweep resumes in its folder).

    Returns
    -------
    Path
        ``path``; nothing is created.
    """
    p = check_figure_dir(path, what)
    if p.exists():
        pid = live_lock_pid(p)
        if pid is not None:
            raise PncliError(f"{what} {p}: in use by a live run (pid {pid}); give another folder")
        marker = holds_run(p)
        if marker is not None and marker != resume_marker and not force:
            if resume_marker is None or not (p / resume_marker).exists():
                raise PncliError(f"{what} {p}: already holds a run ({marker}); give a new folder "
                                 "or --force to replace it")
    return p


def check_figure_dir(path, what: str = "--out") -> Path:
    """A folder that figures or tables go into: existing and writable, or creatable."""
    p = Path(path)
    if str(path).strip() == "":
        raise PncliError(f"{what}: an empty path; give a folder")
    if p.exists():
        if not p.is_dir():
            raise PncliError(f"{what} {p}: exists and is not a folder")
        _writable_dir(p, what, p)
    else:
        _writable_dir(_first_existing(p), what, p)
    return p


def make_dir(path, what: str = "--out") -> Path:
    """``mkdir -p`` with a one-line error."""
    p = Path(path)
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise PncliError(f"{what} {p}: cannot create the folder ({_oserror_text(exc)})") from None
    return p


def check_output_file(path, what: str) -> Path:
    """Refuse an output file whose folder does not exist or cannot be written, or a folder."""
    p = Path(path)
    if str(path).strip() == "":
        raise PncliError(f"{what}: an empty path; give a file")
    if p.is_dir():
        raise PncliError(f"{what} {p}: is a folder; give a file path")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.exists():
        raise PncliError(f"{what} {p}: folder {parent} does not exist")
    _writable_dir(parent, what, p)
    if p.exists() and not os.access(p, os.W_OK):
        raise PncliError(f"{what} {p}: the file is not writable")
    return p


def read_input_text(path, what: str) -> str:
    """The text of an input file; a missing, binary or unreadable file is one line."""
    p = Path(path)
    if not p.exists():
        raise PncliError(f"{what} {p}: no such file")
    if p.is_dir():
        raise PncliError(f"{what} {p}: is a folder; give a file")
    try:
        return p.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise PncliError(f"{what} {p}: not a text (UTF-8 TOML) file") from None
    except OSError as exc:
        raise PncliError(f"{what} {p}: cannot read it ({_oserror_text(exc)})") from None


def check_timeout_s(value: float, what: str = "--timeout", max_s: float = 3600.0) -> float:
    """A finite timeout in (0, ``max_s``] seconds."""
    if not (isinstance(value, (int, float)) and math.isfinite(value) and 0 < value <= max_s):
        raise PncliError(f"{what} {value}: a finite number of seconds in (0, {max_s:g}] is required")
    return float(value)


_SCHEMES = ("tcp", "tls", "ws", "wss", "inproc", "ucx")


def check_scheduler_url(url: str) -> str:
    """A Dask scheduler address ``tcp://HOST:PORT`` (or tls://, ws://, ...)."""
    try:
        u = urlsplit(url if "://" in url else f"tcp://{url}")
        port = u.port
    except ValueError:
        port = None
        u = None
    if u is None or u.scheme not in _SCHEMES or not u.hostname or port is None or " " in url:
        raise PncliError(f"--scheduler {url!r}: not a scheduler address; use tcp://HOST:PORT")
    return url


class RunDirLock:
    """The lock of a claimed run folder: release it when the run ends (removes the lock file)."""

    def __init__(self, folder: Path, fd: int, created: bool):
        self.folder = Path(folder)
        self.fd = fd
        #: this run created the folder (a refusal afterwards may remove it)
        self.created = created

    def release(self) -> None:
        if self.fd is None:
            return
        try:
            os.unlink(self.folder / LOCK_NAME)
        except OSError:
            pass
        try:
            os.close(self.fd)
        except OSError:
            pass
        self.fd = None

    def abandon(self) -> None:
        """Release and remove the folder if this run created it and left it empty."""
        self.release()
        if self.created:
            try:
                self.folder.rmdir()
            except OSError:
                pass


def _lock(folder: Path, created: bool, what: str, force: bool, check_markers: bool) -> RunDirLock:
    try:
        fd = os.open(folder / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        if created:
            _rmdir_quiet(folder)
        raise PncliError(f"{what} {folder}: cannot write in it ({_oserror_text(exc)})") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        try:
            pid = os.read(fd, 32).decode().strip()
        except (OSError, UnicodeDecodeError):
            pid = "?"
        os.close(fd)
        raise PncliError(f"{what} {folder}: in use by a live run (pid {pid or '?'}); give another folder") from None
    lk = RunDirLock(folder, fd, created)
    if check_markers and not force:
        marker = holds_run(folder)
        if marker is not None:  # another run finished in it since the check
            lk.release()
            raise PncliError(f"{what} {folder}: already holds a run ({marker}); give a new folder "
                             "or --force to replace it")
    try:
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
    except OSError as exc:
        lk.abandon()
        raise PncliError(f"{what} {folder}: cannot write in it ({_oserror_text(exc)})") from None
    return lk


def _rmdir_quiet(p: Path) -> None:
    try:
        p.rmdir()
    except OSError:
        pass


def claim_run_dir(path, what: str = "--out", force: bool = False, check_markers: bool = True) -> RunDirLock:
    """Create ``path`` (and its parents) and lock it for this run.

    Refused (:class:`PncliError`, exit 2; a folder created here is removed again) when
    the folder cannot be created, is locked by a live run, or holds a run and ``force``
    is False.  With ``force`` the previous run's record, summary and figures are removed.
    """
    p = Path(path)
    created = not p.exists()
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise PncliError(f"{what} {p}: cannot create the folder ({_oserror_text(exc)})") from None
    lk = _lock(p, created, what, force, check_markers)
    if force and check_markers:
        _clear_previous_run(p)
    return lk


def _clear_previous_run(p: Path) -> None:
    figs = []
    try:
        figs = json.loads((p / "summary.json").read_text()).get("figures", [])
    except (OSError, ValueError, AttributeError):
        pass
    for f in [*figs, p / "record.mcap", p / "record.mcap.truncated", p / "summary.json"]:
        fp = Path(f)
        if fp.is_file() and fp.resolve().parent == p.resolve():
            try:
                fp.unlink()
            except OSError:
                pass


def claim_new_dir(logs_dir, name: str) -> RunDirLock:
    """A new, unique folder ``<logs_dir>/<time>-<name>[-N]`` created atomically and locked.

    Two runs started in the same second get different folders (``mkdir`` without
    ``exist_ok`` is the arbiter).
    """
    logs = Path(logs_dir)
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    try:
        logs.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise PncliError(f"logs folder {logs}: cannot create it ({_oserror_text(exc)})") from None
    for i in range(1, 10000):
        p = logs / (f"{stamp}-{name}" if i == 1 else f"{stamp}-{name}-{i}")
        try:
            p.mkdir()
        except FileExistsError:
            continue
        except OSError as exc:
            raise PncliError(f"logs folder {logs}: cannot create a run folder ({_oserror_text(exc)})") from None
        return _lock(p, True, "run folder", False, False)
    raise PncliError(f"logs folder {logs}: no free run folder name for {stamp}-{name}")


def atomic_write_text(path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file and ``os.replace``.

    A full disk leaves the previous file (or none), never a truncated one; the
    ``OSError`` is raised after the temporary file is removed.
    """
    p = Path(path)
    tmp = p.with_name(f".{p.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, p)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def is_disk_full(exc: BaseException) -> bool:
    return isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT)
