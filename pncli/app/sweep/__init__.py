"""Parameter sweeps of an experiment on this machine's cores or a Dask cluster (``pncli sweep``)."""

from pncli.app.sweep.grid import Grid, parse_grid_arg, resolve_name
from pncli.app.sweep.run import SweepResult, run_sweep

__all__ = ["Grid", "parse_grid_arg", "resolve_name", "SweepResult", "run_sweep"]
