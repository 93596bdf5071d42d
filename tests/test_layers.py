"""The layering of pncli (docs/architecture.md) is kept by a tool, not by memory.

``lint-imports`` (import-linter) checks the ``[tool.importlinter]`` layers contract of
pyproject.toml: no module imports from a floor above its own (the app at the top, config
and errors at the bottom), the packages of one floor do not import each other, and every
sub-package of pncli is placed on a floor (``exhaustive``).  A new import that climbs,
even inside a function, fails this test.
"""

from pathlib import Path

from importlinter.cli import lint_imports

ROOT = Path(__file__).resolve().parents[1]


def test_layers_contract_is_kept(capsys):
    code = lint_imports(config_filename=str(ROOT / "pyproject.toml"), no_cache=True, no_logo=True)
    out = capsys.readouterr().out
    assert code == 0, out
    assert "1 kept, 0 broken" in out
