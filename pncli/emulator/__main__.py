"""``python -m pncli.emulator``: the ``emulate`` command without the main ``pncli`` group.

An entry point: it runs a command of :mod:`pncli.app`, the one import from below the app
that climbs, declared as such in the import-linter contract (pyproject.toml).
"""

from __future__ import annotations

import sys

import click

from pncli.app.cli_serial import emulate
from pncli.errors import PncliError

__all__ = ["main"]


def main(argv=None) -> int:
    """Run ``emulate``; a :class:`~pncli.errors.PncliError` prints ``error: ...`` and returns 2."""
    try:
        emulate.main(args=argv, prog_name="python -m pncli.emulator", standalone_mode=False)
    except PncliError as e:
        click.echo(f"error: {e}", err=True)
        return 2
    except click.exceptions.Abort:
        return 130
    except click.ClickException as e:
        e.show()
        return e.exit_code
    return 0


if __name__ == "__main__":
    sys.exit(main())
