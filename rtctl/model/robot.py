"""The robot: a planar serial arm of N revolute joints in the vertical plane.

Angles are measured from the downward vertical; joint i's angle is relative
to link i-1.  Every part of rtctl that needs the arm's geometry, inertia,
friction, limits or encoders reads it from :class:`Robot`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rtctl.model.schema import param

# Upper bounds of the arm's numbers.  Why: the dynamics multiply up to four of them
# (m l^2 dq^2, I ddq) and the simulators integrate the products every substep; within these
# bounds every product stays below 1e30, far from float overflow (1.8e308), and each bound is
# beyond any arm rtctl drives (arm A: 0.45 m, 24 kg, 150 Nm).
MAX_LENGTH = 100.0       # m
MAX_MASS = 1e6           # kg, kg m^2
MAX_TORQUE = 1e6         # Nm, Nm s/rad
MAX_ANGLE = 100.0        # rad, 16 turns: a joint limit or a reference beyond is a typo
MAX_SPEED = 1e4          # rad/s, 95,000 rpm
MAX_COUNTS = 2 ** 32     # counts/rev: a 32-bit position register holds one revolution at most
MAX_JOINTS = 32          # the dynamics form and solve an n x n mass matrix every tick (O(n^3))


@dataclass(frozen=True)
class Link:
    length: float = param(doc="joint axis to next joint axis", unit="m", gt=0, le=MAX_LENGTH)
    com: float = param(doc="joint axis to the link's centre of mass", unit="m", ge=0, le=MAX_LENGTH)
    mass: float = param(doc="link mass", unit="kg", gt=0, le=MAX_MASS)
    inertia: float = param(doc="moment of inertia about the centre of mass", unit="kg m^2", ge=0, le=MAX_MASS)
    torque_limit: float = param(doc="drive's peak torque; commands are clamped here", unit="Nm", gt=0,
                                le=MAX_TORQUE)
    encoder_counts: int = param(doc="encoder counts per revolution", ge=1, le=MAX_COUNTS)
    viscous: float = param(0.0, doc="viscous friction coefficient fv", unit="Nm s/rad", ge=0, le=MAX_TORQUE)
    coulomb: float = param(0.0, doc="Coulomb friction level fc (sticks below it)", unit="Nm", ge=0,
                           le=MAX_TORQUE)
    name: str = param("", doc="joint name for logs and telemetry")
    q_min: float | None = param(None, doc="lowest allowed joint angle (a watchdog faults below it)", unit="rad",
                                ge=-MAX_ANGLE, le=MAX_ANGLE)
    q_max: float | None = param(None, doc="highest allowed joint angle (a watchdog faults above it); "
                                          "above q_min", unit="rad", ge=-MAX_ANGLE, le=MAX_ANGLE,
                                gt_field="q_min")
    dq_max: float | None = param(None, doc="highest allowed joint speed |dq|", unit="rad/s", gt=0, le=MAX_SPEED)


@dataclass(frozen=True)
class Robot:
    name: str = param(doc="robot name")
    links: tuple[Link, ...] = param(doc="links from the base outwards", min_len=1, max_len=MAX_JOINTS)
    gravity: float = param(9.81, doc="gravitational acceleration, acting downwards", unit="m/s^2", ge=0,
                           le=100.0)   # 10 g: a centrifuge, not an arm
    payload: float = param(0.0, doc="point mass at the tip of the last link", unit="kg", ge=0, le=MAX_MASS)

    @property
    def n_joints(self) -> int:
        return len(self.links)

    def torque_limits(self) -> np.ndarray:
        return np.array([lk.torque_limit for lk in self.links])

    def encoder_counts(self) -> np.ndarray:
        return np.array([lk.encoder_counts for lk in self.links], dtype=np.int64)

    def viscous(self) -> np.ndarray:
        return np.array([lk.viscous for lk in self.links])

    def coulomb(self) -> np.ndarray:
        return np.array([lk.coulomb for lk in self.links])

    def joint_limits(self) -> np.ndarray:
        """Per joint ``[q_min, q_max, dq_max]``, infinite where not configured."""
        inf = np.inf
        return np.array([[-inf if lk.q_min is None else lk.q_min, inf if lk.q_max is None else lk.q_max,
                          inf if lk.dq_max is None else lk.dq_max] for lk in self.links])

    def rigid_bodies(self) -> np.ndarray:
        """Per link ``[length, com, mass, inertia]`` with the payload folded
        into the last link (a point mass on a rigid link is the same rigid
        body with a shifted centre of mass and a larger inertia)."""
        out = np.array([[lk.length, lk.com, lk.mass, lk.inertia] for lk in self.links], dtype=float)
        if self.payload > 0:
            length, com, mass, inertia = out[-1]
            total = mass + self.payload
            new_com = (mass * com + self.payload * length) / total
            new_inertia = inertia + mass * (com - new_com) ** 2 + self.payload * (length - new_com) ** 2
            out[-1] = [length, new_com, total, new_inertia]
        return out
