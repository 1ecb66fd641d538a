"""One exception tree for everything a user can get wrong or a run can hit.

The CLI prints ``str(error)`` on one line (``rtctl: error: ...``, no
traceback) and exits with the code each class names below; messages
therefore say what is wrong, where (file, key path, line, CAN id) and,
where it helps, what would be accepted.

A fault during a run is not an exception: the loop latches it, stops the
arm and the run exits 1 (``rtctl.runtime.loop``).
"""


class RtctlError(Exception):
    """Base of every error rtctl raises on purpose.  Exit code 2 unless a subclass says otherwise."""


class ConfigError(RtctlError):
    """A configuration file, key or override is missing, malformed or out of range.  Exit code 2."""


class TrajectoryError(RtctlError):
    """A trajectory cannot be built (bad table file, bad columns, time not increasing).  Exit code 2."""


class DriverError(RtctlError):
    """The hardware is unavailable: a driver backend cannot open the bus, a drive does not
    answer or cannot be enabled at set-up.  Exit code 3, which the systemd unit retries
    with a back-off (the drive may just be powered off).

    The base driver also raises it for lifecycle misuse (``read()`` on a closed
    driver, ``enable()`` before ``open()``): programming errors that no command
    line can reach, so they need no exit code of their own.
    """


class BackendUnavailable(ConfigError):
    """A backend named in the config cannot be imported (a missing optional library):
    an installation or config problem, not the hardware.  Exit code 2."""


class BusConfigError(DriverError, ConfigError):
    """A CAN bus whose arguments python-can refuses: an interface it does not know, one whose
    library is missing (msgpack for udp_multicast), a bad argument.  The driver cannot open
    (a DriverError), and no retry mends it (a ConfigError): exit code 2."""


class DriveMismatch(DriverError, ConfigError):
    """A drive that answers but does not fit the run file: another device profile, no cyclic
    synchronous torque mode, a torque range below the robot's limit, a cycle object it does not
    take, an EDS that lacks what the set-up needs.  The driver cannot go on (a DriverError), and
    no retry mends it (a ConfigError: the drive, its EDS or the config must change): exit code 2,
    so the systemd unit does not restart into the same refusal every 20 s."""
