"""pncli: reproduce Takaiwa & Noritsugu's pneumatic compliance display.

Sub-packages, one idea each, in floors (docs/architecture.md; kept by ``lint-imports``),
data flowing one way (backend -> controller -> backend, the recorder listening):

- :mod:`pncli.app`         the command line and everything that chains runs (run all, sweeps)
- :mod:`pncli.fitrig`      the simulator fitted to a rig's records
- :mod:`pncli.experiments` the paper's experiments, each with a fixed lifecycle; the tick loop
- :mod:`pncli.plotting`    figures, made from records
- :mod:`pncli.recorder`    MCAP records
- :mod:`pncli.emulator`    the simulated rig behind the serial protocol
- :mod:`pncli.compliance`  the compliance display (contact point, stiffness, Eq. 11)
- :mod:`pncli.backends`    the device interface and its simulated and serial backends
- :mod:`pncli.control`     the position control system (Fig. 3)
- :mod:`pncli.estimation`  the link force without a force sensor (Eq. 3, Eq. 17)
- :mod:`pncli.plant`       the simulated rig: cylinders, chambers, valves, platform, sensors
- :mod:`pncli.kinematics`  Stewart geometry, IK, Newton-Raphson FK, Jacobian (Eq. 2, Eq. 9), rotations
- :mod:`pncli.protocol`    the wire protocol shared by the serial host and the emulator
- :mod:`pncli.samples`     the sample and command of one tick
- :mod:`pncli.config`      typed, validated parameter and experiment files (TOML)
"""

import os as _os

# The simulator's and the controller's matrices are 6 x 6: threads of the BLAS under numpy only
# compete with the other runs of a sweep or `pncli run all` (one process per core; measured:
# 16-point sweep 1.5-1.67x on 2 workers with them, 1.8x without).  Set before numpy loads;
# a value in the environment wins.
for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_name, "1")

__version__ = "0.1.0"
__all__ = ["__version__", "numba_cache_dir"]


def numba_cache_dir(root=None, base=None):
    """numba's cache folder for this source tree: ``base`` (``$NUMBA_CACHE_DIR``, else
    ``$XDG_CACHE_HOME/pncli/numba`` or ``~/.cache/pncli/numba``) joined with a hash of every
    module of ``root`` (this package) that holds a compiled kernel.

    numba checks a cached function against its own file only: a kernel that calls or inlines
    kernels of other files (the plant's period, the session's blocks) would be loaded stale
    after an edit or an upgrade of those files, and run the former code.  A folder per
    version of the kernels' sources cannot hold a stale entry.
    """
    import hashlib
    import re
    from pathlib import Path
    root = Path(__file__).resolve().parent if root is None else Path(root)
    if base is None:
        base = _os.environ.get("NUMBA_CACHE_DIR") or _os.path.join(
            _os.environ.get("XDG_CACHE_HOME") or _os.path.join(_os.path.expanduser("~"), ".cache"), "pncli", "numba")
    h = hashlib.sha256()
    for f in sorted(root.rglob("*.py")):
        text = f.read_bytes()
        if re.search(rb"^@njit", text, re.M):
            h.update(f.relative_to(root).as_posix().encode() + b"\0" + text)
    key = h.hexdigest()[:16]
    if _os.path.basename(_os.path.normpath(str(base))) == key:   # already this tree's (a child process)
        return str(base)
    return _os.path.join(str(base), key)


def _use_numba_cache_dir() -> None:
    """Point numba at :func:`numba_cache_dir` (before numba is imported; after, through its config)."""
    try:
        d = numba_cache_dir()
        _os.makedirs(d, exist_ok=True)
    except OSError:   # no writable cache folder: numba's own default (next to the sources)
        return
    _os.environ["NUMBA_CACHE_DIR"] = d
    import sys
    if "numba" in sys.modules:
        sys.modules["numba"].config.CACHE_DIR = d


_use_numba_cache_dir()
