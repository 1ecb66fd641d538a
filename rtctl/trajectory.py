"""Reference trajectories, evaluated once per tick into a preallocated array.

A reference row per joint holds, for tick k (t = kT):
  REF_Q      q_d(k)       rad
  REF_DQ     dq_d(k)      rad/s
  REF_DDQ    ddq_d(k)     rad/s^2
  REF_AHEAD  q_d(k + 2)   rad  (the backstepping's r = 2 step look-ahead, eq. 25)
"""
from __future__ import annotations

REF_Q, REF_DQ, REF_DDQ, REF_AHEAD = 0, 1, 2, 3
REF_WIDTH = 4
LOOKAHEAD_TICKS = 2
