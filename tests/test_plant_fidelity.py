"""Both simulated plants follow the exact two-link model (tests/oracle.py).

Open loop (zero torque, released from a non-trivial pose and velocity, no
link spinning), within 1e-4 rad over 5 s; under PD control on the plant's
true state with sample-and-hold torque at 2.5 ms, tracking the paper's
reference, within 1e-6 rad over 20 s.  Every backend runs at its default
options.  Each oracle trajectory is computed once per module.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from rtctl.drivers.base import Measurement
from rtctl.drivers.sim.analytic_arm import AnalyticPlant
from rtctl.drivers.sim.pymunk_arm import PymunkPlant

from oracle import TwoLinkArm, closed_loop

PERIOD = 0.0025                                  # s
OPEN_LOOP_TICKS = round(5.0 / PERIOD)
PD_TICKS = round(20.0 / PERIOD)
OPEN_LOOP_BOUND = 1e-4                           # rad
PD_BOUND = 1e-6                                  # rad
BACKENDS = [AnalyticPlant, PymunkPlant]

# the paper's reference (section 5.3): (b + c sin(w t)) (1 - exp(d t^3)), per joint
PAPER = [(math.pi / 4, math.pi / 18, -2.0, 5.0), (math.pi / 3, 25 * math.pi / 36, -1.8, 1.0)]
PD_GAINS = {"arm_a": ((500.0, 50.0), (50.0, 5.0)), "pelican": ((200.0, 20.0), (20.0, 2.0))}  # (kp, kd) per joint


def paper_reference(t: float) -> tuple[np.ndarray, np.ndarray]:
    """Reference angles (rad) and velocities (rad/s) at t (s)."""
    q, dq = np.empty(2), np.empty(2)
    for i, (b, c, d, w) in enumerate(PAPER):
        envelope = 1.0 - math.exp(d * t ** 3)
        d_envelope = -3.0 * d * t ** 2 * math.exp(d * t ** 3)
        q[i] = (b + c * math.sin(w * t)) * envelope
        dq[i] = c * w * math.cos(w * t) * envelope + (b + c * math.sin(w * t)) * d_envelope
    return q, dq


def zero_torque(k, q, dq):
    return np.zeros(2)


def pd_tracking(robot_name: str):
    """tau = kp (q_d - q) + kd (dq_d - dq), on the paper's reference."""
    (kp1, kd1), (kp2, kd2) = PD_GAINS[robot_name]
    kp, kd = np.array([kp1, kp2]), np.array([kd1, kd2])

    def control(k, q, dq):
        q_d, dq_d = paper_reference(k * PERIOD)
        return kp * (q_d - q) + kd * (dq_d - dq)
    return control


def run_plant(cls, robot, q0, dq0, n_ticks: int, control) -> np.ndarray:
    """True angles (n_ticks + 1, 2) of a plant at its default options."""
    plant = cls(robot, PERIOD, cls.Options(initial_q=q0, initial_dq=dq0))
    m = Measurement(robot.n_joints)
    out = np.empty((n_ticks + 1, robot.n_joints))
    with plant:
        plant.enable()
        for k in range(n_ticks + 1):
            plant.read(m)
            out[k] = m.q_true
            plant.write(control(k, m.q_true, m.dq_true))
    return out


class Case:
    """A scenario with its oracle trajectory, computed on first use."""

    def __init__(self, robot, q0, dq0, n_ticks, control):
        self.robot, self.q0, self.dq0, self.n_ticks, self.control = robot, q0, dq0, n_ticks, control
        self.expected = closed_loop(TwoLinkArm.from_robot(robot), q0, dq0, PERIOD, n_ticks, control)

    def max_error(self, cls) -> float:
        actual = run_plant(cls, self.robot, self.q0, self.dq0, self.n_ticks, self.control)
        return float(np.max(np.abs(actual - self.expected)))


# Starts (rad, rad/s).  Without friction the energy above rest is below what
# link 2 needs to go over the top (2 m2 lc2 g), so it swings but never spins.
GENTLE_START = ((0.35, -0.2), (0.0, 0.5))
# With friction: a wide swing of both links that ends stuck.
WIDE_START = ((1.2, -0.9), (0.0, 4.0))


@pytest.fixture(scope="module", params=["arm_a-friction_off", "arm_a-friction_on", "pelican"])
def open_loop_case(request, arm_a, arm_a_frictionless, pelican):
    robot, start = {"arm_a-friction_off": (arm_a_frictionless, GENTLE_START),
                    "arm_a-friction_on": (arm_a, WIDE_START),
                    "pelican": (pelican, GENTLE_START)}[request.param]
    case = Case(robot, *start, OPEN_LOOP_TICKS, zero_torque)
    assert np.all(np.abs(case.expected[:, 1]) < math.pi), "the scenario must not spin link 2"
    return case


@pytest.fixture(scope="module", params=["arm_a-friction_off", "arm_a-friction_on", "pelican"])
def pd_case(request, arm_a, arm_a_frictionless, pelican):
    robot = {"arm_a-friction_off": arm_a_frictionless, "arm_a-friction_on": arm_a, "pelican": pelican}[request.param]
    return Case(robot, (0.0, 0.0), (0.0, 0.0), PD_TICKS, pd_tracking(robot.name))


@pytest.mark.parametrize("cls", BACKENDS, ids=lambda c: c.__name__)
def test_open_loop_motion_matches_the_exact_model(open_loop_case, cls):
    error = open_loop_case.max_error(cls)
    print(f"\n{cls.__name__} open loop: max |q - q_oracle| = {error:.3g} rad")
    assert error <= OPEN_LOOP_BOUND


@pytest.mark.parametrize("cls", BACKENDS, ids=lambda c: c.__name__)
def test_pd_controlled_motion_matches_the_exact_model(pd_case, cls):
    error = pd_case.max_error(cls)
    print(f"\n{cls.__name__} PD: max |q - q_oracle| = {error:.3g} rad")
    assert error <= PD_BOUND
