"""The loop: tick order, telemetry row semantics, safe stop on a fault, no compilation inside."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from numba.core.registry import CPUDispatcher

from rtctl.runtime import runner
from rtctl.runtime.config import load_run
from rtctl.runtime.loop import Loop
from rtctl.runtime.telemetry import read_telemetry

REPO = Path(__file__).resolve().parents[1]
DEFAULT = REPO / "config" / "default.yaml"


def compiled_signatures() -> int:
    """How many kernel specialisations Numba has compiled so far in rtctl and its drivers."""
    total = 0
    for name, module in list(sys.modules.items()):
        if not (name.startswith("rtctl") or name.startswith("drivers")):
            continue
        for value in vars(module).values():
            if isinstance(value, CPUDispatcher):
                total += len(value.signatures)
    return total


@pytest.mark.parametrize("backend", ["analytic", "pymunk"])
@pytest.mark.parametrize("controller", ["dnbs", "pid", "pd_gravity", "computed_torque"])
@pytest.mark.parametrize("recording", ["t.csv", "t.mcap"])
def test_no_kernel_compiles_inside_the_loop(monkeypatch, tmp_path, backend, controller, recording):
    seen = {}
    original = Loop.run

    def instrumented(self, n_ticks):
        seen["before"] = compiled_signatures()
        result = original(self, n_ticks)
        seen["after"] = compiled_signatures()
        return result

    monkeypatch.setattr(Loop, "run", instrumented)
    cfg = load_run(DEFAULT, [f"driver.backend={backend}", "loop.duration=0.05",
                             f"telemetry.path={tmp_path / recording}"]
                   + ([] if controller == "dnbs" else [f"controller={REPO}/config/controllers/{controller}.yaml"]))
    runner.execute(runner.build(cfg))
    assert seen["after"] == seen["before"]


def run(tmp_path, *overrides):
    tel = tmp_path / "tel.csv"
    cfg = load_run(DEFAULT, ["driver.backend=analytic", f"telemetry.path={tel}", *overrides])
    summary = runner.execute(runner.build(cfg))
    columns, rows = read_telemetry(tel)
    return summary, {name: rows[:, i] for i, name in enumerate(columns)}


def test_telemetry_row_holds_the_measurement_and_the_torque_applied_until_the_next_tick(tmp_path):
    summary, tel = run(tmp_path, "loop.duration=0.1", "driver.actuation_delay_ticks=1")
    assert summary["ticks"] == 40 and len(tel["t"]) == 40
    np.testing.assert_allclose(tel["t"], np.arange(40) * 0.0025)
    # with a one-tick delay the torque applied in row k is the command of row k - 1
    np.testing.assert_array_equal(tel["tau1"][1:], np.clip(tel["tau1_cmd"][:-1], -150, 150))
    assert tel["tau1"][0] == 0.0


def test_a_nonfinite_weight_stops_the_run_with_torque_off_in_the_same_tick(tmp_path, monkeypatch):
    from rtctl.control.dnbs import DNBS
    original = DNBS.step

    def poisoned(self, q, dq, ref, tau):
        original(self, q, dq, ref, tau)
        if self._ticks_seen == 21:     # warm-up's step, then ticks 0..20
            self.u.W[0, 0] = np.nan    # a NaN appears in joint 1's weights at tick 20
        self._ticks_seen += 1

    monkeypatch.setattr(DNBS, "step", poisoned)
    monkeypatch.setattr(DNBS, "_ticks_seen", 0, raising=False)
    summary, tel = run(tmp_path, "loop.duration=0.5")
    assert [f["reason"] for f in summary["faults"]] == ["nonfinite_state"]
    assert summary["faults"][0]["tick"] == 20
    assert summary["ticks"] == 21 and len(tel["t"]) == 21     # the faulted tick is recorded
    assert tel["tau1"][-1] == 0.0 and tel["tau2"][-1] == 0.0   # torque off in that tick
    assert tel["tau1"][-2] != 0.0


def test_long_saturation_faults_when_configured_to(tmp_path):
    summary, tel = run(tmp_path, "loop.duration=1.0", "watchdogs.saturation_action=fault",
                       "watchdogs.saturation_time=0.05", "robot.links.1.torque_limit=0.5")
    fault = summary["faults"][0]
    assert fault["reason"] == "saturation" and fault["joint"] == 2
    assert tel["tau2"][-1] == 0.0
    assert np.all(np.abs(tel["tau2_cmd"][-20:]) >= 0.5)   # 20 ticks = 0.05 s at the limit, then the fault
    assert np.abs(tel["tau2_cmd"][-21]) < 0.5


def test_long_saturation_only_warns_by_default(tmp_path):
    summary, _ = run(tmp_path, "loop.duration=0.5", "watchdogs.saturation_time=0.05",
                     "robot.links.1.torque_limit=0.5", "watchdogs.max_tracking_error=[]")   # 0.5 Nm: lost
    assert summary["faults"] == []
    assert summary["warnings"][0]["reason"] == "saturation"
    assert summary["ticks"] == 200


class StallingTime:
    """Fake monotonic time for the real-time clock: sleeps advance it; ``stall_at`` tick's read stalls it."""

    def __init__(self, period: float, stall_at: int, stall_periods: float):
        self.now, self.period = 1000.0, period
        self.reads, self.stall_at, self.stall = 0, stall_at, stall_periods * period

    def monotonic(self) -> float:
        return self.now

    def sleep(self, s: float) -> None:
        self.now += s

    def on_read(self) -> None:
        if self.reads == self.stall_at:
            self.now += self.stall              # the machine stalls inside this tick
        self.reads += 1


def test_after_a_stall_the_reference_goes_on_from_where_it_was_not_from_the_wall_clock():
    """Tick 100 took 10.5 periods (26 ms: within max_command_gap): ticks 101-109 are skipped (the clock never
    runs ticks in a burst). The arm was not controlled meanwhile, so the motion's clock waits for it: the
    reference is the one 9 ticks behind the loop's, not the wall clock's, which would have jumped 9 ticks ahead
    and had the controller catch up at full torque."""
    from rtctl.runtime.clock import RealtimeClock
    cfg = load_run(DEFAULT, ["driver.backend=analytic", "loop.duration=1.0"])
    parts = runner.build(cfg)
    period = cfg.loop.period
    fake = StallingTime(period, stall_at=100, stall_periods=10.5)
    read = parts.driver.read

    def stalling_read(meas):
        fake.on_read()
        read(meas)

    parts.driver.read = stalling_read
    loop = runner.make_loop(parts, RealtimeClock(period, monotonic=fake.monotonic, sleep=fake.sleep))
    parts.driver.open()
    parts.driver.enable()
    try:
        loop.warmup()
        loop.run(200)
    finally:
        parts.driver.close()
    assert loop.fault is None
    assert loop.lag == 9 and loop.ticks == 191
    expected = np.zeros_like(loop.ref)
    parts.trajectory.evaluate(199 - 9, expected)      # the paper's run starts on its trajectory: no approach
    np.testing.assert_array_equal(loop.ref, expected)
