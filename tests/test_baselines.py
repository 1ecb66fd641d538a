"""The baseline controllers: decentralized PID, PD + gravity, computed torque."""
from pathlib import Path

import numpy as np
import pytest
import yaml

from rtctl.control import CONTROLLERS, controller_class
from rtctl.control.computed_torque import ComputedTorque
from rtctl.control.computed_torque import Params as CTParams
from rtctl.control.pd_gravity import Params as PDGParams
from rtctl.control.pd_gravity import PDGravity
from rtctl.control.pid import PID
from rtctl.control.pid import Params as PIDParams
from rtctl.model.dynamics import gravity_torque, rigid_body_terms, work_array
from rtctl.model.errors import ConfigError
from rtctl.model.schema import build
from rtctl.model.trajectory import REF_DDQ, REF_DQ, REF_Q, REF_WIDTH

from support import arm_a_robot

PROFILES = Path(__file__).resolve().parent.parent / "config" / "controllers"
T = 0.0025
ARM_A = arm_a_robot()


def reference(q=(0.0, 0.0), dq=(0.0, 0.0), ddq=(0.0, 0.0)):
    ref = np.zeros((len(q), REF_WIDTH))
    ref[:, REF_Q], ref[:, REF_DQ], ref[:, REF_DDQ] = q, dq, ddq
    return ref


def pid(**kw):
    gains = dict(kp=(100.0, 10.0), ki=(1000.0, 100.0), kd=(5.0, 1.0))
    gains.update(kw)
    return PID(ARM_A, PIDParams(**gains), T)


def step(c, q, dq, ref):
    tau = np.zeros(len(q))
    c.step(np.asarray(q, float), np.asarray(dq, float), ref, tau)
    return tau


def test_pid_integrator_sums_error_times_period():
    c = pid()
    for _ in range(10):
        step(c, [0.0, 0.0], [0.0, 0.0], reference(q=(0.01, -0.02)))
    np.testing.assert_allclose(c.integral, [10 * 0.01 * T, -10 * 0.02 * T])


def test_pid_derivative_acts_on_reference_minus_measured_velocity():
    c = pid(ki=(0.0, 0.0), kp=(0.0, 0.0))
    tau = step(c, [0.0, 0.0], [0.5, 0.0], reference(dq=(2.0, -1.0)))
    np.testing.assert_allclose(tau, [5.0 * 1.5, 1.0 * -1.0])


def test_pid_output_is_clamped_at_the_torque_limit():
    tau = step(pid(), [0.0, 0.0], [0.0, 0.0], reference(q=(10.0, -10.0)))
    np.testing.assert_array_equal(tau, [150.0, -15.0])


def test_pid_stops_integrating_while_saturated_in_the_errors_direction():
    c = pid()
    for _ in range(100):
        step(c, [0.0, 0.0], [0.0, 0.0], reference(q=(10.0, 10.0)))
    assert (c.integral == 0.0).all()


def test_pid_integrates_out_of_saturation():
    c = pid(kp=(0.0, 0.0), kd=(0.0, 0.0), integral_limit=(1e3, 1e3))
    c.integral[:] = [0.2, 0.2]                 # Ki I = 200 Nm, 20 Nm: saturated
    step(c, [0.0, 0.0], [0.0, 0.0], reference(q=(-0.01, -0.01)))
    np.testing.assert_allclose(c.integral, 0.2 - 0.01 * T)


def test_pid_integral_term_is_bounded_by_the_integral_limit():
    c = pid(kp=(0.0, 0.0), kd=(0.0, 0.0), integral_limit=(30.0, 3.0))
    for _ in range(100000):
        step(c, [0.0, 0.0], [0.0, 0.0], reference(q=(1.0, 1.0)))
    np.testing.assert_allclose(c.ki * c.integral, [30.0, 3.0])


def test_pid_joint_ignores_the_other_joint():
    a, b = pid(), pid()
    ta = step(a, [0.1, 0.2], [0.3, 0.4], reference(q=(0.5, 0.6), dq=(0.7, 0.8)))
    tb = step(b, [0.1, -2.0], [0.3, 9.0], reference(q=(0.5, 3.0), dq=(0.7, -1.0)))
    assert ta[0] == tb[0] and ta[1] != tb[1]


def test_pid_reset_clears_the_integrator():
    c = pid()
    step(c, [0.0, 0.0], [0.0, 0.0], reference(q=(0.1, 0.1)))
    c.reset()
    assert (c.integral == 0.0).all()


def test_pd_gravity_at_zero_error_outputs_exactly_the_holding_torque():
    c = PDGravity(ARM_A, PDGParams(kp=(5000.0, 500.0), kv=(60.0, 5.0)), T)
    q = np.array([0.7, -1.2])
    g = np.zeros(2)
    gravity_torque(q, ARM_A.rigid_bodies(), ARM_A.gravity, g)
    np.testing.assert_array_equal(step(c, q, [0.0, 0.0], reference(q=q)), g)


def test_pd_gravity_holding_torque_gives_zero_acceleration():
    c = PDGravity(ARM_A, PDGParams(kp=(5000.0, 500.0), kv=(60.0, 5.0)), T)
    q, body = np.array([1.1, 0.4]), ARM_A.rigid_bodies()
    tau = step(c, q, [0.0, 0.0], reference(q=q))
    M, bias = np.zeros((2, 2)), np.zeros(2)
    rigid_body_terms(q, np.zeros(2), body, ARM_A.gravity, M, bias, work_array(2))
    np.testing.assert_allclose(np.linalg.solve(M, tau - bias), 0.0, atol=1e-12)


def test_computed_torque_at_zero_error_is_inverse_dynamics():
    c = ComputedTorque(ARM_A, CTParams(kp=(1e4, 1e4), kv=(200.0, 200.0)), T)
    q, dq, ddq, body = np.array([0.3, 1.4]), np.array([-0.8, 2.1]), np.array([5.0, -3.0]), ARM_A.rigid_bodies()
    M, bias = np.zeros((2, 2)), np.zeros(2)
    rigid_body_terms(q, dq, body, ARM_A.gravity, M, bias, work_array(2))
    tau = step(c, q, dq, reference(q=q, dq=dq, ddq=ddq))
    np.testing.assert_allclose(tau, M @ ddq + bias, rtol=1e-13)


def test_computed_torque_friction_compensation_uses_the_reference_velocity():
    on = ComputedTorque(ARM_A, CTParams(kp=(1e4, 1e4), kv=(200.0, 200.0), friction_compensation=True), T)
    off = ComputedTorque(ARM_A, CTParams(kp=(1e4, 1e4), kv=(200.0, 200.0)), T)
    q, dq, ref = [0.3, 1.4], [0.0, 0.0], reference(q=(0.3, 1.4), dq=(0.0, 0.0))
    dq_d = np.array([1.5, -0.5])
    ref[:, REF_DQ] = dq_d
    np.testing.assert_allclose(step(on, q, dq, ref) - step(off, q, dq, ref),
                               ARM_A.viscous() * dq_d + ARM_A.coulomb() * np.sign(dq_d), rtol=1e-12)


@pytest.mark.parametrize("cls, params", [
    (PID, PIDParams(kp=(1.0,) * 3, ki=(1.0, 1.0), kd=(1.0, 1.0))),
    (PDGravity, PDGParams(kp=(1.0,) * 3, kv=(1.0, 1.0))),
    (ComputedTorque, CTParams(kp=(1.0,) * 3, kv=(1.0, 1.0)))])
def test_wrong_gain_count_names_the_key(cls, params):
    with pytest.raises(ConfigError, match=r"controller\.kp: 3 values given, the robot has 2 joints"):
        cls(ARM_A, params, T)


@pytest.mark.parametrize("name, decentralized, model_based", [
    ("pid", True, False), ("pd_gravity", False, True), ("computed_torque", False, True), ("dnbs", True, False)])
def test_controllers_declare_their_structure(name, decentralized, model_based):
    cls = controller_class(name)
    assert (cls.name, cls.decentralized, cls.model_based) == (name, decentralized, model_based)


@pytest.mark.parametrize("path", sorted(PROFILES.glob("*.yaml")), ids=lambda p: p.name)
def test_profile_builds_and_runs_on_its_robot(path, three_link):
    robot = three_link if path.stem.endswith("_three_link") else ARM_A
    n = robot.n_joints
    tree = yaml.safe_load(path.read_text())
    cls = controller_class(tree.pop("type"))
    c = cls(robot, build(cls.Params, tree, ("controller",), lambda p: ""), T)
    c.warmup()
    q = np.linspace(0.1, 0.2, n)
    ref = np.zeros((n, REF_WIDTH))
    ref[:, REF_Q] = q
    assert np.isfinite(step(c, q, np.zeros(n), ref)).all()


def test_every_registered_controller_has_a_profile():
    assert set(CONTROLLERS) <= {p.stem for p in PROFILES.glob("*.yaml")}
