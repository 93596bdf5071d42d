"""Parameter and experiment files: bad input is refused with the key and the file named."""

import math

import pytest

from pncli.errors import ConfigError
from pncli.plant.params import default_rig_path, load_rig


def write_variant(tmp_path, old, new):
    text = default_rig_path().read_text()
    assert old in text
    p = tmp_path / "rig.toml"
    p.write_text(text.replace(old, new, 1))
    return p


def test_default_rig_has_a_source_for_every_value(rig):
    import dataclasses
    n_fields = sum(len(dataclasses.fields(getattr(rig, f.name))) for f in dataclasses.fields(rig)
                   if dataclasses.is_dataclass(getattr(rig, f.name)))
    assert len(rig.sources()) == n_fields


@pytest.mark.parametrize("old,new,match", [
    ("bore_m = { value = 0.010", "bore_mm = { value = 0.010", "unknown key 'cylinder.bore_mm'"),
    ("bore_m = { value = 0.010, source = \"paper §2\" }\n", "", "missing value 'cylinder.bore_m'"),
    ("bore_m = { value = 0.010", "bore_m = { value = 0.0", "'cylinder.bore_m' = 0 must be > 0"),
    ("bore_m = { value = 0.010", "bore_m = { value = -0.01", "must be > 0"),
    ("bore_m = { value = 0.010", "bore_m = { value = nan", "'cylinder.bore_m' is nan"),
    ("bore_m = { value = 0.010", "bore_m = { value = \"ten\"", "must be a number"),
])
def test_bad_rig_file_is_refused(tmp_path, old, new, match):
    p = write_variant(tmp_path, old, new)
    with pytest.raises(ConfigError) as ei:
        load_rig(p)
    msg = str(ei.value)
    assert match in msg
    assert str(p) in msg
    assert "\n" not in msg


def test_missing_and_malformed_files(tmp_path):
    with pytest.raises(ConfigError, match="no such file"):
        load_rig(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[cylinder\nbore_m = 1")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_rig(bad)


def test_rig_owner_file_replaces_the_default(tmp_path):
    p = write_variant(tmp_path, "bore_m = { value = 0.010", "bore_m = { value = 0.012")
    r = load_rig(p)
    assert math.isclose(r.cylinder.area_m2, math.pi * 0.012 ** 2 / 4)


def test_numba_cache_folder_follows_the_kernels_sources(tmp_path):
    """numba checks a cached kernel against its own file only: the cache folder is keyed by every
    kernel file, so an edit of a callee's file cannot leave its caller's entry stale."""
    from pncli import numba_cache_dir
    (tmp_path / "plant").mkdir()
    kern = tmp_path / "plant" / "core.py"
    kern.write_text("from numba import njit\n\n@njit(cache=True)\ndef f(x):\n    return x + 1\n")
    other = tmp_path / "cli.py"
    other.write_text("print('no kernel')\n")
    base = tmp_path / "cache"
    d0 = numba_cache_dir(tmp_path, base)
    assert d0.startswith(str(base)) and d0 != str(base)
    other.write_text("print('still no kernel')\n")
    assert numba_cache_dir(tmp_path, base) == d0                   # not a kernel file
    kern.write_text(kern.read_text().replace("x + 1", "x + 2"))
    d1 = numba_cache_dir(tmp_path, base)
    assert d1 != d0                                                  # a kernel changed: a new folder
    assert numba_cache_dir(tmp_path, d1) == d1                       # a child process keeps it
