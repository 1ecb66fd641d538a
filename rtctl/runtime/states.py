"""The loop's lifecycle states: the numbers the loop keeps (and writes to telemetry) and their names.

Here, not in :mod:`rtctl.runtime.loop`, so that ``rtctl status`` can name a
state without importing the loop and every kernel module behind it.  The
transitions are the loop's (see its module docstring).

- hold      the drives are enabled; the controller holds the arm at a pose
- approach  a smooth bounded move from where the arm is to a target (the trajectory's start, a pose)
- run       the trajectory
- stopping  the controlled stop (SS1): the reference comes to rest under feedback, then torque off
- stopped   the drives are disabled
- fault     a fault is latched; the drives are disabled (or a stop under feedback is taking them there)
"""

HOLD, APPROACH, RUN, STOPPING, STOPPED, FAULT = range(6)
STATE_NAMES = ("hold", "approach", "run", "stopping", "stopped", "fault")   # indexed by the numbers above
ENABLED = (HOLD, APPROACH, RUN, STOPPING)       # states with the drives enabled (torque may be on)
