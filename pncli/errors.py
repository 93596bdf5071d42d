"""Errors that the CLI turns into a one-line message and exit code 2."""

__all__ = ["PncliError", "ConfigError", "KinematicsError", "RunAborted", "DeviceFault"]


class PncliError(Exception):
    """An error caused by the user's input or the environment (exit code 2, no traceback)."""

    exit_code = 2


class ConfigError(PncliError):
    """A parameter or experiment file is malformed (unknown key, missing value, bad number)."""


class KinematicsError(PncliError):
    """Forward kinematics did not converge, or a pose lies outside the workspace."""


class RunAborted(PncliError):
    """A run was stopped for safety (stroke or force limit, link lost); the record is finalised."""


class DeviceFault(RunAborted):
    """The device did not do what it was asked (ARM refused or unconfirmed, watchdog trips
    beyond the re-arm budget, disarmed mid-run): a safety stop, the record is finalised."""
