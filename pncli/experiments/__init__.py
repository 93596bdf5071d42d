"""The paper's experiments, each declared in ``experiments/<name>.toml`` and run by :mod:`.runner`."""

from pncli.experiments.registry import EXPERIMENTS, get_experiment

__all__ = ["EXPERIMENTS", "get_experiment"]
