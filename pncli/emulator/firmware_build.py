"""Build the reference firmware (``firmware/`` beside ``pncli/``) with a C compiler.

- :func:`build_host_library`: the core and the host "board" (``firmware/port/host``) as a
  shared library for the firmware in the loop, with the system C compiler (``$CC``, else
  ``cc`` or ``gcc``), cached by a hash of the sources, the compiler and the flags (no
  binary is committed);
- :func:`cross_compile`: the core for a Cortex-M4 (``arm-none-eabi-gcc -Os -Wall -Werror
  -mcpu=cortex-m4 -mthumb``), with its flash and RAM sizes from ``arm-none-eabi-size``;
- :func:`measure_tick_time`: the host-measured time per tick (``firmware/port/host/bench.c``).
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from pncli.errors import PncliError

__all__ = ["FirmwareUnavailable", "FIRMWARE_DIR", "CORE_SOURCES", "HOST_FLAGS", "CROSS_FLAGS", "find_cc",
           "build_host_library", "cross_compile", "measure_tick_time"]

#: The firmware sources (a checkout: ``firmware/`` sits beside the ``pncli`` package).
FIRMWARE_DIR = Path(__file__).resolve().parents[2] / "firmware"
#: The portable core (what a board port compiles).
CORE_SOURCES = ("core/pn_frame.c", "core/pn_fw.c")
CORE_HEADERS = ("core/hal.h", "core/pn_frame.h", "core/pn_fw.h", "core/pn_messages.h")
HOST_SOURCES = ("port/host/hal_host.c",)
TEMPLATE_SOURCE = "port/template/board.c"
#: Host build: strict C99, every warning an error.
HOST_FLAGS = ("-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic", "-fPIC", "-shared")
#: Cortex-M4 build of the issue: size-optimised, no warning allowed.
CROSS_FLAGS = ("-std=c99", "-Os", "-Wall", "-Wextra", "-Werror", "-pedantic", "-mcpu=cortex-m4", "-mthumb",
               "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16", "-ffunction-sections", "-fdata-sections")


class FirmwareUnavailable(PncliError):
    """No C compiler, no firmware sources, or the build failed."""


def _sources_dir() -> Path:
    if not (FIRMWARE_DIR / "core" / "pn_fw.c").exists():
        raise FirmwareUnavailable(f"firmware sources not found in {FIRMWARE_DIR} (a source checkout is needed)")
    return FIRMWARE_DIR


def find_cc() -> str | None:
    """The system C compiler: ``$CC``, else ``cc``, else ``gcc`` (None if there is none)."""
    env = os.environ.get("CC")
    if env and shutil.which(env):
        return shutil.which(env)
    for name in ("cc", "gcc"):
        p = shutil.which(name)
        if p:
            return p
    return None


def _cache_root() -> Path:
    base = os.environ.get("PNCLI_FIRMWARE_CACHE")
    if base:
        return Path(base)
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "pncli" / "firmware"


def _compiler_id(cc: str) -> str:
    try:
        return subprocess.run([cc, "--version"], capture_output=True, text=True, timeout=30).stdout
    except (OSError, subprocess.SubprocessError):
        return cc


def build_host_library(cache_dir: str | Path | None = None) -> Path:
    """Compile the firmware core and the host board into a shared library (cached).

    Parameters
    ----------
    cache_dir : path, optional
        Where to keep the build (default ``$PNCLI_FIRMWARE_CACHE``, else
        ``~/.cache/pncli/firmware``).

    Returns
    -------
    Path
        The ``libpnfw.so`` to load with :mod:`ctypes`.

    Raises
    ------
    FirmwareUnavailable
        No C compiler, no sources, or a compile error (its first lines are in the message).
    """
    src = _sources_dir()
    cc = find_cc()
    if cc is None:
        raise FirmwareUnavailable("no C compiler found (looked for $CC, cc, gcc): the firmware in the loop "
                                  "needs one, e.g. `apt-get install gcc`")
    files = CORE_SOURCES + CORE_HEADERS + HOST_SOURCES
    h = hashlib.sha256()
    for f in files:
        h.update(f.encode() + b"\0" + (src / f).read_bytes())
    h.update(" ".join(HOST_FLAGS).encode() + _compiler_id(cc).encode())
    out_dir = Path(cache_dir) if cache_dir is not None else _cache_root()
    lib = out_dir / h.hexdigest()[:16] / "libpnfw.so"
    if lib.exists():
        return lib
    lib.parent.mkdir(parents=True, exist_ok=True)
    tmp = lib.with_name(f".libpnfw.{os.getpid()}.so")
    cmd = [cc, *HOST_FLAGS, "-I", str(src / "core"), *(str(src / f) for f in CORE_SOURCES + HOST_SOURCES),
           "-o", str(tmp)]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        tmp.unlink(missing_ok=True)
        with contextlib.suppress(OSError):
            lib.parent.rmdir()
        msg = " | ".join((r.stderr or r.stdout).strip().splitlines()[:4]) or f"exit status {r.returncode}"
        raise FirmwareUnavailable(f"the firmware does not build with {cc}: {msg}")
    os.replace(tmp, lib)
    return lib


def cross_compile(out_dir: str | Path, gcc: str = "arm-none-eabi-gcc") -> dict:
    """Compile the core for a Cortex-M4 with :data:`CROSS_FLAGS`; sizes from ``arm-none-eabi-size``.

    Returns
    -------
    dict
        ``objects`` (paths), ``text``, ``data``, ``bss`` (bytes, summed over the core's
        objects), ``flash_bytes`` (text + data), ``ram_bytes`` (data + bss, static RAM; the
        stack is the port's), ``warnings`` (compiler stderr, empty if clean), ``size_output``;
        ``image``: the same sizes of a whole linked image (core + ``port/template/board.c`` +
        newlib-nano's startup, ``memcpy``, ``memset``; ``--gc-sections``).

    Raises
    ------
    FirmwareUnavailable
        No cross compiler, or the core does not compile (a warning is an error).
    """
    src = _sources_dir()
    exe = shutil.which(gcc)
    size = shutil.which(gcc.replace("gcc", "size"))
    if exe is None or size is None:
        raise FirmwareUnavailable(f"{gcc} not found (Debian: apt-get install gcc-arm-none-eabi)")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    objs, warnings = [], []
    for f in CORE_SOURCES:
        o = out / (Path(f).stem + ".o")
        r = subprocess.run([exe, *CROSS_FLAGS, "-I", str(src / "core"), "-c", str(src / f), "-o", str(o)],
                           capture_output=True, text=True)
        if r.returncode != 0:
            raise FirmwareUnavailable(f"{f} does not compile for Cortex-M4: {r.stderr.strip()}")
        warnings.append(r.stderr.strip())
        objs.append(o)
    r = subprocess.run([size, "-t", *map(str, objs)], capture_output=True, text=True, check=True)
    total = [ln for ln in r.stdout.splitlines() if "TOTALS" in ln][0].split()
    text, data, bss = (int(x) for x in total[:3])
    out_d = {"objects": [str(o) for o in objs], "text": text, "data": data, "bss": bss,
             "flash_bytes": text + data, "ram_bytes": data + bss, "warnings": "\n".join(w for w in warnings if w),
             "size_output": r.stdout, "image": None}
    # a whole image: the core, the board template and newlib-nano's startup and memcpy/memset
    elf = out / "pnfw-template.elf"
    r = subprocess.run([exe, *CROSS_FLAGS, "-I", str(src / "core"), *(str(src / f) for f in CORE_SOURCES),
                        str(src / TEMPLATE_SOURCE), "--specs=nano.specs", "--specs=nosys.specs",
                        "-Wl,--gc-sections", "-o", str(elf)], capture_output=True, text=True)
    if r.returncode != 0:
        raise FirmwareUnavailable(f"the template image does not build for Cortex-M4: {r.stderr.strip()}")
    out_d["warnings"] = "\n".join(w for w in (out_d["warnings"], r.stderr.strip()) if w)
    r = subprocess.run([size, str(elf)], capture_output=True, text=True, check=True)
    text_i, data_i, bss_i = (int(x) for x in r.stdout.splitlines()[1].split()[:3])
    out_d["image"] = {"elf": str(elf), "text": text_i, "data": data_i, "bss": bss_i,
                      "flash_bytes": text_i + data_i, "ram_bytes": data_i + bss_i, "size_output": r.stdout}
    return out_d


def measure_tick_time(ticks: int = 100_000, cc: str | None = None) -> dict:
    """Host-measured time of the firmware's work per tick (``firmware/port/host/bench.c``).

    Each measured tick is what the main loop does in one period on a busy link: the
    COMMAND's 22 bytes through :c:func:`pn_fw_rx_byte`, :c:func:`pn_fw_process_rx` (decode,
    validate, queue) and :c:func:`pn_fw_run_tick` (latch, ADC read, SAMPLE assembly, COBS,
    CRC, write); every few ticks a HELLO and an ARM as well (the costliest replies).

    Returns
    -------
    dict
        ``ticks``, ``mean_us``, ``p99_us``, ``max_us`` (the worst tick seen, host noise included)
        and ``heavy_median_us`` (the median of the costliest path: COMMAND + HELLO + ARM +
        tick), thread CPU time in microseconds.
    """
    src = _sources_dir()
    cc = cc or find_cc()
    if cc is None:
        raise FirmwareUnavailable("no C compiler found (looked for $CC, cc, gcc)")
    with tempfile.TemporaryDirectory() as d:
        exe = Path(d) / "bench"
        cmd = [cc, "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-I", str(src / "core"),
               *(str(src / f) for f in CORE_SOURCES), str(src / "port/host/bench.c"), "-o", str(exe)]
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode != 0:
            raise FirmwareUnavailable(f"bench does not build: {r.stderr.strip()}")
        r = subprocess.run([str(exe), str(int(ticks))], capture_output=True, text=True, check=True, timeout=120)
    vals = dict(re.findall(r"(\w+)=([0-9.]+)", r.stdout))
    return {"ticks": int(vals["ticks"]), "mean_us": float(vals["mean_us"]), "p99_us": float(vals["p99_us"]),
            "max_us": float(vals["max_us"]), "heavy_median_us": float(vals["heavy_median_us"]),
            "output": r.stdout.strip()}


def main(argv=None) -> int:
    """``python -m pncli.emulator.firmware_build [--cross] [--bench N]``: build and report."""
    ap = argparse.ArgumentParser(prog="python -m pncli.emulator.firmware_build",
                                 description="Build the reference firmware for the host; optionally "
                                             "cross-compile it for Cortex-M4 and time its ticks.")
    ap.add_argument("--cross", action="store_true", help="cross-compile the core for Cortex-M4 and print its size")
    ap.add_argument("--bench", type=int, default=0, metavar="N", help="time N ticks on the host (0: no)")
    a = ap.parse_args(argv)
    try:
        print(f"host library: {build_host_library()}")
        if a.cross:
            with tempfile.TemporaryDirectory() as d:
                r = cross_compile(d)
            print("arm-none-eabi-gcc " + " ".join(CROSS_FLAGS) + " -c " + " ".join(CORE_SOURCES))
            print("warnings: " + (r["warnings"] or "none"))
            print(r["size_output"].replace(d + "/", "").rstrip())
            print(f"core: flash {r['flash_bytes']} B (text + data), static RAM {r['ram_bytes']} B (data + bss)")
            im = r["image"]
            print(f"image with port/template + newlib-nano startup: flash {im['flash_bytes']} B, "
                  f"static RAM {im['ram_bytes']} B (stack not included)")
        if a.bench:
            r = measure_tick_time(a.bench)
            print(f"host tick time over {r['ticks']} ticks: mean {r['mean_us']:.3f} us, "
                  f"p99 {r['p99_us']:.3f} us, max {r['max_us']:.3f} us; costliest path (COMMAND + HELLO + ARM "
                  f"+ tick) median {r['heavy_median_us']:.3f} us")
    except FirmwareUnavailable as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
