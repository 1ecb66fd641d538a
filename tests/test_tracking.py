"""Issue 3's goals as behaviour: the shipped DNBS profiles track the paper's experiment on
the simulated arm, ahead of the PID tuned by the same tool, and do not drift.

Deterministic simulations on the analytic plant (the same trajectories, friction,
quantization and torque limits as pymunk; docs/tracking.md): accuracy, not timing.
"""
from __future__ import annotations

from pathlib import Path

import pytest

from rtctl.runtime import runner
from rtctl.runtime.config import load_run

REPO = Path(__file__).resolve().parents[1]
PROFILES = REPO / "config" / "controllers"
TABLE_1 = (4.1611e-5, 1.3e-3)     # rad, the paper's joint 1 and joint 2
BUS = ("driver.actuation_delay_ticks=1", "driver.encoder_noise_counts=2")


def run(profile: str, *overrides: str, duration: float = 20.0) -> dict:
    cfg = load_run(REPO / "config" / "default.yaml",
                   ["driver.backend=analytic", f"controller={PROFILES / profile}", *overrides])
    return runner.execute(runner.build(runner.with_overrides(cfg, duration)), log=lambda _: None)


def rms(summary: dict) -> list[float]:
    return [j["rms"] for j in summary["joints"]]


def test_the_default_profile_meets_table_1_without_saturating_or_growing():
    s = run("dnbs_tuned.yaml")
    assert not s["faults"]
    for joint, goal in zip(s["joints"], TABLE_1):
        assert joint["rms"] <= goal
        assert joint["sat_fraction"] < 0.01
        assert joint["rms_tail"] <= joint["rms"] * 1.05   # the last 5 s: no growth


def test_the_default_profile_tracks_closer_than_the_tuned_pid():
    dnbs, pid = rms(run("dnbs_tuned.yaml")), rms(run("pid_tuned.yaml"))
    assert all(d < p for d, p in zip(dnbs, pid)), (dnbs, pid)


def test_through_the_drive_bus_the_bus_profile_tracks_closer_than_the_bus_tuned_pid():
    dnbs, pid = rms(run("dnbs_bus_tuned.yaml", *BUS)), rms(run("pid_bus_tuned.yaml", *BUS))
    assert all(d < p for d, p in zip(dnbs, pid)), (dnbs, pid)


@pytest.mark.parametrize("profile, overrides", [("dnbs_tuned.yaml", ()), ("dnbs_bus_tuned.yaml", BUS)])
def test_fifteen_minutes_of_the_paper_trajectory_do_not_make_the_learned_weights_drift(profile, overrides):
    # before the terms' Q, leak and bound were set, alpha's tanh terms grew an extra position
    # gain over minutes and the default run went unstable after ~10 min (docs/tracking.md)
    first = rms(run(profile, *overrides))
    late = run(profile, *overrides, duration=900.0)
    assert not late["faults"]
    for joint, start in zip(late["joints"], first):
        assert joint["rms_tail"] <= 1.5 * start
        assert joint["sat_fraction"] == 0.0
