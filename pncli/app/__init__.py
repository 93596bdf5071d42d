"""The application layer: the command line and everything that chains runs.

The top floor of pncli (docs/architecture.md): :mod:`.cli` (the ``pncli`` group and its
entry point), :mod:`.cli_common` (options and exit codes shared by the commands), the
commands of each part (:mod:`.cli_records` plot and compare, :mod:`.cli_estimation`, :mod:`.cli_serial`, :mod:`.cli_recorder`,
:mod:`.cli_fitrig`), :mod:`.report` (``pncli run all`` and its report) and
:mod:`.sweep` (``pncli sweep``).  Nothing below this package imports it
(``lint-imports``, the ``[tool.importlinter]`` contract in pyproject.toml).
"""
