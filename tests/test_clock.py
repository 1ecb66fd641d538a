"""The real-time clock keeps absolute deadlines and skips whole missed periods (fake time)."""
from __future__ import annotations

import pytest

from rtctl.runtime.clock import RealtimeClock

T = 0.0025


class FakeTime:
    def __init__(self):
        self.now = 100.0
        self.sleeps = []

    def monotonic(self):
        return self.now

    def sleep(self, s):
        self.sleeps.append(s)
        self.now += s


def clock():
    fake = FakeTime()
    c = RealtimeClock(T, monotonic=fake.monotonic, sleep=fake.sleep)
    c.start()
    return c, fake


def test_wait_sleeps_to_the_absolute_start_of_the_tick():
    c, fake = clock()
    fake.now += 0.0007                     # tick 0 took 0.7 ms
    assert c.wait(1) == 1
    assert fake.now == pytest.approx(100.0 + T)
    assert c.latency == pytest.approx(0.0)


def test_lateness_of_one_tick_does_not_shift_the_next_deadline():
    c, fake = clock()
    fake.now += 1.2 * T                    # tick 0 overran by 0.2 T
    assert c.late(0)
    assert c.wait(1) == 1                  # starts at once, already 0.2 T late
    assert c.latency == pytest.approx(0.2 * T)
    fake.now += 0.1 * T
    c.wait(2)
    assert fake.now == pytest.approx(100.0 + 2 * T)   # back on the original grid


def test_whole_missed_periods_are_reported_for_skipping():
    c, fake = clock()
    fake.now += 3.5 * T                    # tick 0 ran for 3.5 periods
    assert c.wait(1) == 3                  # ticks 1 and 2 are gone; tick 3 runs 0.5 T late
    assert c.latency == pytest.approx(2.5 * T)   # woke 2.5 T after tick 1 should have started
    assert fake.sleeps == []


def test_a_tick_ending_before_its_deadline_is_not_late():
    c, fake = clock()
    fake.now += 0.9 * T
    assert not c.late(0)


def test_spin_margin_sleeps_short_of_the_start_and_spins_the_rest():
    fake = FakeTime()
    c = RealtimeClock(T, spin_margin=0.0005, monotonic=fake.monotonic, sleep=fake.sleep)
    c.start()
    fake.now += 0.001
    spins = []

    def monotonic():                       # each poll while spinning advances 0.1 ms
        if fake.sleeps:
            fake.now += 0.0001
            spins.append(fake.now)
        return fake.now

    c._monotonic = monotonic
    assert c.wait(1) == 1
    assert fake.sleeps == [pytest.approx(T - 0.001 - 0.0005)]
    assert len(spins) >= 5 and fake.now >= 100.0 + T
