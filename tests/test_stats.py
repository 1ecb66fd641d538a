"""The run's figures: eq. 27's RMS and its square, maxima, saturation, the tail window."""
from __future__ import annotations

import math

import numpy as np
import pytest

from rtctl.drivers.base import Measurement
from rtctl.model.trajectory import REF_Q, REF_WIDTH
from rtctl.runtime.stats import TrackingStats

T = 0.0025


def feed(stats, errors, taus, tau_cmds=None):
    """One tick per row: joint errors (ref - measured), applied and commanded torques."""
    n = errors.shape[1]
    meas, ref = Measurement(n), np.zeros((n, REF_WIDTH))
    meas.q_true[:] = 0.0
    for k, (e, tau) in enumerate(zip(errors, taus)):
        ref[:, REF_Q] = e
        cmd = tau if tau_cmds is None else tau_cmds[k]
        stats.accumulate(k, ref, meas, np.asarray(cmd, float), np.asarray(tau, float))


def test_rms_is_eq_27_and_ms_its_square():
    errors = np.array([[1e-3, 2e-3], [-3e-3, 0.0], [2e-3, -2e-3], [0.0, 4e-3]])
    stats = TrackingStats(np.array([150.0, 15.0]), T, len(errors))
    feed(stats, errors, np.zeros_like(errors))
    t = len(errors) * T
    for i, joint in enumerate(stats.joints()):
        eq27 = math.sqrt(np.sum(errors[:, i] ** 2 * T) / t)
        assert joint["rms"] == pytest.approx(eq27, rel=1e-12)
        assert joint["ms"] == pytest.approx(eq27 ** 2, rel=1e-12)
        assert joint["max_abs_err"] == pytest.approx(np.abs(errors[:, i]).max())


def test_saturation_counts_commands_at_or_beyond_the_limit():
    taus = np.array([[150.0], [10.0], [-150.0], [149.9]])
    cmds = np.array([[400.0], [10.0], [-150.0], [149.9]])
    stats = TrackingStats(np.array([150.0]), T, 4)
    feed(stats, np.zeros((4, 1)), taus, cmds)
    joint = stats.joints()[0]
    assert joint["sat_fraction"] == 0.5
    assert joint["max_abs_tau"] == 150.0


def test_tail_window_covers_only_the_last_seconds():
    n = 4000                      # 10 s
    errors = np.zeros((n, 1))
    errors[-2000:] = 1e-3         # the last 5 s only
    stats = TrackingStats(np.array([1.0]), T, n, tail_s=5.0)
    feed(stats, errors, np.zeros_like(errors))
    joint = stats.joints()[0]
    assert joint["rms_tail"] == pytest.approx(1e-3)
    assert joint["rms"] == pytest.approx(1e-3 / math.sqrt(2))


def test_true_angle_error_is_nan_without_a_plant():
    stats = TrackingStats(np.array([1.0]), T, 2)
    meas, ref = Measurement(1), np.zeros((1, REF_WIDTH))
    stats.accumulate(0, ref, meas, np.zeros(1), np.zeros(1))
    assert math.isnan(stats.joints()[0]["rms_true"])
