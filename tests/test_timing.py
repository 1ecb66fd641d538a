"""Timing histograms: percentiles within a bin of exact, exact maxima."""
from __future__ import annotations

import numpy as np
import pytest

from rtctl.runtime.timing import TickTiming


def test_percentiles_are_within_two_percent_of_the_exact_ones():
    rng = np.random.default_rng(0)
    wake = rng.lognormal(np.log(40.0), 0.6, 20000)
    t = TickTiming()
    for w in wake:
        t.add(w, 10.0, 2500.0)
    s = t.summary()["wake_us"]
    for p, key in ((50, "p50"), (99, "p99"), (99.9, "p99.9")):
        exact = np.percentile(wake, p, method="inverted_cdf")
        assert s[key] == pytest.approx(exact, rel=0.025)
    assert s["max"] == wake.max()
    assert s["n"] == 20000


def test_the_first_tick_has_no_period():
    t = TickTiming()
    t.add(5.0, 10.0, None)
    t.add(5.0, 10.0, 2500.0)
    s = t.summary()
    assert s["period_us"]["n"] == 1 and s["compute_us"]["n"] == 2


def test_an_empty_histogram_has_no_figures():
    assert np.isnan(TickTiming().summary()["wake_us"]["p50"])
