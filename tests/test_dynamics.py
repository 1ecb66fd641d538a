"""rtctl.model.dynamics against the textbook two-link formulas, and the properties
any rigid-body model must have: symmetric positive definite inertia, energy
conserved without friction, a payload that is just a point mass at the tip."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from rtctl.drivers.base import Measurement
from rtctl.drivers.sim.analytic_arm import AnalyticPlant
from rtctl.model.dynamics import (
    gravity_torque,
    kinetic_energy,
    potential_energy,
    rigid_body_terms,
    work_array,
)

from oracle import TwoLinkArm

rng = np.random.default_rng(20110207)
STATES = [(rng.uniform(-math.pi, math.pi, 2), rng.uniform(-5.0, 5.0, 2)) for _ in range(50)]


def model_terms(robot, q, dq):
    """M, C dq + g and g from rtctl.model.dynamics."""
    body, n = robot.rigid_bodies(), robot.n_joints
    M, h, g = np.empty((n, n)), np.empty(n), np.empty(n)
    rigid_body_terms(q, dq, body, robot.gravity, M, h, work_array(n))
    gravity_torque(q, body, robot.gravity, g)
    return M, h, g


def tip_jacobian(robot, q) -> np.ndarray:
    """d(tip position)/dq, (2, n), from the tip at sum_j l_j (sin th_j, -cos th_j)."""
    th = np.cumsum(q)
    lengths = np.array([lk.length for lk in robot.links])
    J = np.zeros((2, len(q)))
    for k in range(len(q)):
        J[0, k] = np.sum(lengths[k:] * np.cos(th[k:]))
        J[1, k] = np.sum(lengths[k:] * np.sin(th[k:]))
    return J


@pytest.mark.parametrize("robot_name", ["arm_a", "pelican"])
def test_two_link_model_matches_the_textbook_formulas(robot_name, request):
    robot = request.getfixturevalue(robot_name)
    arm = TwoLinkArm.from_robot(robot)
    for q, dq in STATES:
        M, h, g = model_terms(robot, q, dq)
        m11, m12, m22 = arm.mass_matrix(q[1])
        np.testing.assert_allclose(M, [[m11, m12], [m12, m22]], rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(h, arm.bias(q[0], q[1], dq[0], dq[1]), rtol=1e-12, atol=1e-11)
        np.testing.assert_allclose(g, arm.bias(q[0], q[1], 0.0, 0.0), rtol=1e-12, atol=1e-12)


def test_arm_a_mass_matrix_matches_the_published_check(arm_a):
    for q2 in (0.0, 1.0, 2.5):
        M, _, _ = model_terms(arm_a, np.array([0.0, q2]), np.zeros(2))
        c = math.cos(q2)
        np.testing.assert_allclose(M, [[2.351 + 0.1676 * c, 0.102 + 0.0838 * c], [0.102 + 0.0838 * c, 0.102]],
                                   atol=6e-4)


def test_three_link_mass_matrix_is_symmetric_positive_definite(three_link):
    for _ in range(50):
        M, _, _ = model_terms(three_link, rng.uniform(-math.pi, math.pi, 3), np.zeros(3))
        np.testing.assert_array_equal(M, M.T)
        assert np.linalg.eigvalsh(M).min() > 0.0


def test_a_payload_is_a_point_mass_at_the_tip(three_link):
    payload = 2.5
    loaded = dataclasses.replace(three_link, payload=payload)
    for _ in range(20):
        q, dq = rng.uniform(-math.pi, math.pi, 3), np.zeros(3)
        M0, _, g0 = model_terms(three_link, q, dq)
        M1, _, g1 = model_terms(loaded, q, dq)
        J = tip_jacobian(three_link, q)
        np.testing.assert_allclose(M1, M0 + payload * J.T @ J, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(g1, g0 + payload * three_link.gravity * J[1], rtol=1e-12, atol=1e-12)


def test_the_analytic_plant_conserves_energy_without_friction(arm_a_frictionless):
    robot, body = arm_a_frictionless, arm_a_frictionless.rigid_bodies()
    plant = AnalyticPlant(robot, 0.0025, AnalyticPlant.Options(initial_q=(1.0, -0.6), initial_dq=(0.5, 1.0)))
    m = Measurement(2)

    def energy():
        return kinetic_energy(m.q_true, m.dq_true, body) + potential_energy(m.q_true, body, robot.gravity)
    plant.open()
    plant.read(m)
    start = energy()
    drift = 0.0
    for _ in range(2000):                       # 5 s, torque off
        plant.read(m)
        drift = max(drift, abs(energy() - start))
    assert drift < 1e-8 * abs(start)
