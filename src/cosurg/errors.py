"""One root for every error a user can cause.

The CLI catches :class:`CosurgError`, prints its message on one line and exits
with status 2. Anything else is a bug and keeps its traceback.
"""

from __future__ import annotations


class CosurgError(Exception):
    """Root of all user-facing errors (bad file, bad config, device gone)."""


class DataError(CosurgError):
    """A data file is missing, malformed or fails validation."""


class ConfigError(CosurgError):
    """A configuration value or a command-line option is invalid."""


class StoreError(CosurgError):
    """A study database is missing, foreign or has an unsupported schema."""


class RobotError(CosurgError):
    """A robot backend is unknown, unavailable or was used wrongly."""


class ConformanceError(ConfigError):
    """An implementation of a swap point (robot backend, input device) breaks its contract.

    Raised by the ``check_*`` conformance functions, each message naming the sub-check.
    """


class DeviceError(CosurgError):
    """An input device is missing, unavailable or stopped answering."""
