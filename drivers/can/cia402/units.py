"""How a CiA 402 drive's numbers relate to its joint: counts, velocity units, direction, zero offset, gear.

Per joint: q = direction (counts - zero_offset) 2 pi / counts_per_rev and
dq = direction velocity / velocity_per_rad_s (the ``can_servo`` driver keys).
Both are per JOINT revolution and rad/s: for a geared joint they are the
motor's figures times the gear ratio (a 2^17-count motor encoder behind a
10:1 gear is 1310720 counts per joint revolution).

Torque is the motor's: 0x6071 / 0x6077 are per mille of the motor's rated
torque 0x6076, so the joint feels gear_ratio * gear_efficiency times it:
joint Nm = direction * permille / 1000 * rated * gear_ratio * gear_efficiency.
One efficiency both ways is a simplification (a gear back-driven loses more
than it does driving); it is what the emulator models too.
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
    gear: float = 1.0          # motor revolutions per joint revolution
    efficiency: float = 1.0    # of the gear, 0.01 <= e <= 1

    @property
    def torque_gain(self) -> float:
        """Joint Nm per motor Nm."""
        return self.gear * self.efficiency

    def counts(self, q: float) -> int:
        return self.offset + math.floor(self.sign * q * self.cpr / TWO_PI)

    def angle(self, counts: int) -> float:
        return self.sign * (counts - self.offset) * TWO_PI / self.cpr

    def velocity(self, units: int) -> float:
        return self.sign * units / self.velocity_per_rad_s


def joint_scales(robot: Robot, options) -> list[JointScale]:
    """Per joint units of the ``driver`` section; raises ConfigError when a list has neither 0 nor n entries."""
    n = robot.n_joints
    cpr = _per_joint(options.counts_per_rev, n, "counts_per_rev", robot.encoder_counts().astype(float))
    vel = _per_joint(options.velocity_per_rad_s, n, "velocity_per_rad_s", cpr / TWO_PI)
    sign = _per_joint(options.direction, n, "direction", np.ones(n))
    offset = _per_joint(options.zero_offset, n, "zero_offset", np.zeros(n))
    gear, efficiency = gears(options.gear_ratio, options.gear_efficiency, n, "driver")
    if len(options.nodes) != n or len(set(options.nodes)) != n:
        raise ConfigError(f"driver.nodes: give {n} distinct node ids, one per joint, got {list(options.nodes)}")
    if options.master_node in options.nodes:
        raise ConfigError(f"driver.master_node: {options.master_node} is also a drive's node id")
    return [JointScale(float(cpr[i]), float(vel[i]), float(sign[i]), int(offset[i]), float(gear[i]),
                       float(efficiency[i])) for i in range(n)]


def gears(ratio, efficiency, n: int, section: str) -> tuple[np.ndarray, np.ndarray]:
    """Per joint gear ratio and efficiency of ``section`` (driver, emulator); empty lists: 1."""
    return (_per_joint(ratio, n, "gear_ratio", np.ones(n), section),
            _per_joint(efficiency, n, "gear_efficiency", np.ones(n), section))


def _per_joint(values, n: int, key: str, default: np.ndarray, section: str = "driver") -> np.ndarray:
    if len(values) == 0:
        return np.asarray(default, dtype=float)
    if len(values) != n:
        raise ConfigError(f"{section}.{key}: {len(values)} values for {n} joints (give {n} or none)")
    return np.array(values, dtype=float)
