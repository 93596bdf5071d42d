"""Typed, validated configuration files (rig parameters and experiments)."""

from pncli.config.schema import Param, load_toml, build, param, section_sources

__all__ = ["Param", "param", "build", "load_toml", "section_sources"]
