"""The single-slot mailbox that carries one operator command from the command server to the loop.

The command server (rtctl.runtime.commands, in the supervisor thread) validates
a request, then :meth:`Mailbox.post`\\ s it; the loop looks at the slot once a
tick (:meth:`Mailbox.pending`), acts on it or refuses it by the state it is
in, and :meth:`Mailbox.answer`\\ s with a code of :data:`ANSWERS`.  The slot's
arrays are made once; a tick that takes a command copies a pose and reads two
integers, and allocates nothing.

One command at a time: posting while the loop has not taken the last one is
refused (busy).  The counters are plain integers written by one side each
(``posted`` by the server, ``taken`` by the loop), so the interpreter's lock is
all the synchronisation needed: the server writes the fields, then ``posted``;
the loop reads ``posted``, the fields, then writes ``answer`` and ``taken``.
"""
from __future__ import annotations

import numpy as np

# Command kinds (0: none).
HOLD, START, STOP, MOVE, PLAY, RESET = 1, 2, 3, 4, 5, 6
KIND_NAMES = ("", "hold", "start", "stop", "move", "play", "reset")

# The loop's answers.
ACCEPTED = 0
WRONG_STATE = 1      # the command makes no sense in the loop's state (start while faulted, move while running)
CAUSE_PRESENT = 2    # reset: the fault's cause is still there (the measurement, the driver's own fault)
DRIVES_FAILED = 3    # the drives could not be enabled again (their error is in the log and the record)
ANSWERS = ("accepted", "refused in this state", "refused: the fault's cause is still present",
           "refused: the drives could not be enabled")


class Mailbox:
    def __init__(self, n_joints: int):
        self.kind = 0
        self.pose = np.zeros(n_joints)    # MOVE: the target angles, rad
        self.trajectory = None            # PLAY: a built and warmed-up Trajectory
        self.posted = 0                   # written by the server only
        self.taken = 0                    # written by the loop only
        self.code = ACCEPTED              # the loop's answer to command number `taken`

    # -- the server's side ----------------------------------------------------------------
    def post(self, kind: int, pose=None, trajectory=None) -> int | None:
        """Put a command in the slot; its number, or None if the last one was not taken yet."""
        if self.posted != self.taken:
            return None
        self.kind = kind
        if pose is not None:
            self.pose[:] = pose
        self.trajectory = trajectory
        self.posted += 1
        return self.posted

    def answered(self, number: int) -> bool:
        return self.taken >= number

    # -- the loop's side ------------------------------------------------------------------
    def pending(self) -> bool:
        return self.posted != self.taken

    def answer(self, code: int) -> None:
        self.code = code
        self.taken = self.posted
