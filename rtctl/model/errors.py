"""One exception tree for everything a user can get wrong or a run can hit.

The CLI prints ``str(error)`` on one line and exits non-zero; messages
therefore say what is wrong, where (file, key path, line, CAN id) and,
where it helps, what would be accepted.
"""


class RtctlError(Exception):
    """Base of every error rtctl raises on purpose."""


class ConfigError(RtctlError):
    """A configuration file, key or override is missing, malformed or out of range."""


class TrajectoryError(RtctlError):
    """A trajectory cannot be built (bad table file, bad columns, time not increasing)."""


class DriverError(RtctlError):
    """A driver backend cannot be opened, enabled or talked to."""


class BackendUnavailable(DriverError):
    """A backend named in the config cannot be imported (missing optional library)."""
