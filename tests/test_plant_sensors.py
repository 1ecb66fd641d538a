"""What a simulated plant's encoders and drives report, and its lifecycle.

The emulation lives in drivers/sim/driver.py and is the same for every
physics backend, so most tests use the fast analytic plant; behaviours that
depend on the physics (friction, torque off, N links) run on both.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from rtctl.drivers.base import Measurement
from rtctl.drivers.sim.analytic_arm import AnalyticPlant
from rtctl.drivers.sim.pymunk_arm import PymunkPlant
from rtctl.model.errors import ConfigError, DriverError

PERIOD = 0.0025
BACKENDS = pytest.mark.parametrize("cls", [AnalyticPlant, PymunkPlant], ids=lambda c: c.__name__)


def make(cls, robot, **options):
    return cls(robot, PERIOD, cls.Options(**options))


def readings(plant, n_ticks: int, command=None) -> dict[str, np.ndarray]:
    """Open and enable ``plant``, then read (and write ``command(k)``, if
    given) n_ticks times; the measurements stacked by field."""
    m = Measurement(plant.n_joints)
    rows = {name: [] for name in Measurement.__slots__}
    plant.open()
    plant.enable()
    for k in range(n_ticks):
        plant.read(m)
        for name in rows:
            rows[name].append(getattr(m, name).copy())
        if command is not None:
            plant.write(command(k))
    plant.close()
    return {name: np.array(v) for name, v in rows.items()}


def without_gravity(robot):
    return dataclasses.replace(robot, gravity=0.0)


# -- encoders ------------------------------------------------------------

def test_encoder_angle_is_a_whole_number_of_counts_at_or_below_the_true_angle(arm_a):
    r = readings(make(AnalyticPlant, arm_a, initial_q=(0.123456789, -0.987654321), initial_dq=(1.0, -2.0)), 50)
    step = 2 * math.pi / arm_a.encoder_counts()
    counts = r["q"] / step
    np.testing.assert_allclose(counts, np.round(counts), rtol=0, atol=1e-6)
    assert np.all(r["q"] <= r["q_true"] + 1e-12)
    assert np.all(r["q_true"] - r["q"] < step)


def test_without_quantization_the_encoder_reports_the_true_angle(arm_a):
    r = readings(make(AnalyticPlant, arm_a, initial_q=(0.123456789, -0.987654321), quantize=False), 20)
    np.testing.assert_allclose(r["q"], r["q_true"], rtol=0, atol=1e-15)


def test_velocity_is_the_backward_difference_of_the_encoder_angle(arm_a):
    r = readings(make(AnalyticPlant, arm_a, initial_q=(1.0, -0.5), initial_dq=(0.5, 1.0)), 50)
    np.testing.assert_array_equal(r["dq"][0], 0.0)
    np.testing.assert_allclose(r["dq"][1:], np.diff(r["q"], axis=0) / PERIOD, rtol=1e-12, atol=0)


def test_encoder_noise_is_reproducible_from_its_seed(arm_a):
    def noisy(seed):
        return readings(make(AnalyticPlant, arm_a, encoder_noise_counts=3.0, seed=seed, quantize=False), 20)["q"]
    np.testing.assert_array_equal(noisy(7), noisy(7))
    assert not np.array_equal(noisy(7), noisy(8))


def test_encoder_noise_has_the_configured_standard_deviation(arm_a):
    # the arm hangs at rest at q = 0, so the reading is noise alone
    r = readings(make(AnalyticPlant, arm_a, encoder_noise_counts=3.0, quantize=False), 2000)
    noise_counts = (r["q"] - r["q_true"]) * arm_a.encoder_counts() / (2 * math.pi)
    assert np.all(r["q_true"] == 0.0)
    assert np.std(noise_counts, axis=0) == pytest.approx([3.0, 3.0], rel=0.1)
    assert np.abs(np.mean(noise_counts, axis=0)).max() < 0.5


def test_stamp_is_the_simulated_time_of_the_tick(arm_a):
    r = readings(make(AnalyticPlant, arm_a), 5)
    np.testing.assert_allclose(r["stamp"][:, 0], PERIOD * np.arange(5), rtol=0, atol=1e-15)


def test_first_read_reports_the_initial_state_and_the_next_one_has_advanced(arm_a):
    r = readings(make(AnalyticPlant, arm_a, initial_q=(1.0, -0.5), initial_dq=(0.5, 1.0)), 2)
    np.testing.assert_array_equal(r["q_true"][0], [1.0, -0.5])
    np.testing.assert_array_equal(r["dq_true"][0], [0.5, 1.0])
    assert np.all(r["q_true"][1] != r["q_true"][0])


# -- drives --------------------------------------------------------------

def test_commands_are_clamped_to_the_torque_limit(arm_a):
    plant = make(AnalyticPlant, arm_a)
    plant.open()
    plant.enable()
    plant.write(np.array([1000.0, -1000.0]))
    np.testing.assert_array_equal(plant.applied, [150.0, -15.0])


def test_actuation_delay_applies_each_command_exactly_d_ticks_later(arm_a):
    plant = make(AnalyticPlant, arm_a, actuation_delay_ticks=3)
    plant.open()
    plant.enable()
    applied = []
    for k in range(10):                           # one write per tick, command k + 1
        plant.write(np.array([k + 1.0, -(k + 1.0)]))
        applied.append(plant.applied[0])
    assert applied == [0, 0, 0, 1, 2, 3, 4, 5, 6, 7]


def test_a_delayed_plant_moves_as_an_undelayed_one_driven_d_ticks_later(arm_a):
    def command(k):
        return np.array([20.0 * math.sin(0.05 * k), 3.0 * math.cos(0.07 * k)])
    delayed = readings(make(AnalyticPlant, arm_a, actuation_delay_ticks=2), 200, command)
    shifted = readings(make(AnalyticPlant, arm_a), 200, lambda k: command(k - 2) if k >= 2 else np.zeros(2))
    np.testing.assert_array_equal(delayed["q_true"], shifted["q_true"])


@BACKENDS
def test_an_opened_plant_applies_no_torque_and_the_arm_falls(cls, arm_a_frictionless):
    plant = make(cls, arm_a_frictionless, initial_q=(1.0, 0.0))
    m = Measurement(2)
    plant.open()
    plant.write(np.array([100.0, 10.0]))        # ignored: not enabled
    for _ in range(40):
        plant.read(m)
    np.testing.assert_array_equal(plant.applied, 0.0)
    assert m.q_true[0] < 0.95 and m.dq_true[0] < 0.0


def test_disable_removes_the_torque_at_once_even_with_a_delay(arm_a):
    plant = make(AnalyticPlant, arm_a, actuation_delay_ticks=2)
    plant.open()
    plant.enable()
    for _ in range(3):
        plant.write(np.array([50.0, 5.0]))
    plant.disable()
    np.testing.assert_array_equal(plant.applied, 0.0)
    plant.enable()
    plant.write(np.array([50.0, 5.0]))
    np.testing.assert_array_equal(plant.applied, 0.0)   # the delay line was emptied


# -- friction ----------------------------------------------------------------

@BACKENDS
def test_coulomb_friction_holds_a_joint_against_torque_below_its_level(cls, arm_a):
    robot = without_gravity(arm_a)
    below = 0.9 * robot.coulomb()
    r = readings(make(cls, robot, initial_q=(0.5, -0.5)), 200, lambda k: below)
    np.testing.assert_allclose(r["q_true"], [[0.5, -0.5]] * 200, rtol=0, atol=1e-9)


@BACKENDS
def test_coulomb_friction_gives_way_to_torque_above_its_level(cls, arm_a):
    robot = without_gravity(arm_a)
    above = 1.1 * robot.coulomb() * np.array([1.0, -1.0])
    r = readings(make(cls, robot, initial_q=(0.5, -0.5)), 200, lambda k: above)
    moved = r["q_true"][-1] - [0.5, -0.5]
    assert moved[0] > 1e-3 and moved[1] < -1e-3


# -- N links -------------------------------------------------------------

def test_a_three_link_arm_runs_alike_on_both_backends(three_link):
    def run(cls):
        return readings(make(cls, three_link, initial_q=(0.8, -0.4, 0.6), initial_dq=(0.0, 1.0, -1.0)), 400)["q_true"]
    analytic, pymunk = run(AnalyticPlant), run(PymunkPlant)
    assert analytic.shape == (400, 3)
    assert np.ptp(analytic, axis=0).min() > 0.05          # every link moved
    np.testing.assert_allclose(pymunk, analytic, rtol=0, atol=2e-5)   # measured 4.7e-6


# -- configuration and lifecycle -------------------------------------------

@pytest.mark.parametrize("key", ["initial_q", "initial_dq"])
def test_an_initial_state_of_the_wrong_length_raises_config_error_naming_the_key(arm_a, key):
    with pytest.raises(ConfigError, match=f"driver.{key}"):
        make(AnalyticPlant, arm_a, **{key: (0.1, 0.2, 0.3)})


def test_reading_a_closed_plant_raises_driver_error(arm_a):
    with pytest.raises(DriverError):
        make(AnalyticPlant, arm_a).read(Measurement(2))


def test_enabling_a_closed_plant_raises_driver_error(arm_a):
    with pytest.raises(DriverError):
        make(AnalyticPlant, arm_a).enable()


def test_opening_an_open_plant_raises_driver_error(arm_a):
    plant = make(AnalyticPlant, arm_a)
    plant.open()
    with pytest.raises(DriverError):
        plant.open()


def test_reopening_starts_again_from_the_initial_state(arm_a):
    plant = make(AnalyticPlant, arm_a, initial_q=(1.0, -0.5))
    first = readings(plant, 50)
    again = readings(plant, 50)
    np.testing.assert_array_equal(first["q"], again["q"])


@pytest.mark.parametrize("plant_class", [AnalyticPlant, PymunkPlant])
def test_periods_the_loop_skipped_are_integrated_with_the_torque_held(arm_a, plant_class):
    """Two plants, one read every period and one told of a skipped period: same state, same stamp."""
    from rtctl.drivers.base import Measurement
    a = plant_class(arm_a, 0.0025, plant_class.Options())
    b = plant_class(arm_a, 0.0025, plant_class.Options())
    ma, mb = Measurement(2), Measurement(2)
    tau = np.array([20.0, 3.0])
    with a, b:
        a.enable(), b.enable()
        for plant, m in ((a, ma), (b, mb)):
            plant.read(m)
            plant.write(tau)
        a.read(ma)                      # period 1 (a is read; b skips it)
        a.write(tau)
        b.periods_skipped(1)
        a.read(ma)
        b.read(mb)                      # both at the end of period 2
    np.testing.assert_allclose(mb.q_true, ma.q_true, atol=1e-12)
    assert mb.stamp[0] == ma.stamp[0] == 2 * 0.0025
