"""How a CiA 402 drive's numbers relate to its joint: counts, velocity units, direction, zero offset.

Per joint: q = direction (counts - zero_offset) 2 pi / counts_per_rev and
dq = direction velocity / velocity_per_rad_s (the ``can_servo`` driver keys).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rtctl.model.errors import ConfigError
from rtctl.model.robot import Robot

TWO_PI = 2.0 * math.pi


@dataclass
class JointScale:
    """How a drive's numbers relate to its joint: q = sign (counts - offset) 2 pi / cpr, etc."""
    cpr: float                 # counts per revolution
    velocity_per_rad_s: float  # drive velocity units per rad/s
    sign: float                # +1 or -1: drive positive direction relative to the joint's
    offset: int                # counts at q = 0

    def counts(self, q: float) -> int:
        return self.offset + math.floor(self.sign * q * self.cpr / TWO_PI)

    def angle(self, counts: int) -> float:
        return self.sign * (counts - self.offset) * TWO_PI / self.cpr

    def velocity(self, units: int) -> float:
        return self.sign * units / self.velocity_per_rad_s


def joint_scales(robot: Robot, options) -> list[JointScale]:
    """Per joint units; raises ConfigError when a list has neither 0 nor n entries."""
    n = robot.n_joints
    cpr = _per_joint(options.counts_per_rev, n, "counts_per_rev", robot.encoder_counts().astype(float))
    vel = _per_joint(options.velocity_per_rad_s, n, "velocity_per_rad_s", cpr / TWO_PI)
    sign = _per_joint(options.direction, n, "direction", np.ones(n))
    offset = _per_joint(options.zero_offset, n, "zero_offset", np.zeros(n))
    if len(options.nodes) != n or len(set(options.nodes)) != n:
        raise ConfigError(f"driver.nodes: give {n} distinct node ids, one per joint, got {list(options.nodes)}")
    if options.master_node in options.nodes:
        raise ConfigError(f"driver.master_node: {options.master_node} is also a drive's node id")
    return [JointScale(float(cpr[i]), float(vel[i]), float(sign[i]), int(offset[i])) for i in range(n)]


def _per_joint(values, n: int, key: str, default: np.ndarray) -> np.ndarray:
    if len(values) == 0:
        return np.asarray(default, dtype=float)
    if len(values) != n:
        raise ConfigError(f"driver.{key}: {len(values)} values for {n} joints (give {n} or none)")
    return np.array(values, dtype=float)
