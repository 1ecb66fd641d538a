"""The loop's states: the numbers the loop keeps (and writes to telemetry) and their names.

Here, not in :mod:`rtctl.runtime.loop`, so that ``rtctl status`` can name a
state without importing the loop and every kernel module behind it.  The
transitions are the loop's (see its module docstring).
"""

RUNNING, RAMPING, STOPPED = 0, 1, 2
STATE_NAMES = ("running", "ramping", "stopped")   # indexed by the numbers above
