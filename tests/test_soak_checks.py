"""rtctl soak's measurements and verdicts: process samples from /proc, leak slopes per process, windows of a
real recording, contiguity, the invariants and the report (rtctl/tools/soak/)."""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rtctl.runtime import runner
from rtctl.runtime.config import load_run
from rtctl.runtime.recording import open_recording, open_recordings
from rtctl.runtime.states import HOLD, RUN
from rtctl.runtime.telemetry import TelemetryWriter, columns_for
from rtctl.tools.soak.invariants import (
    check_events,
    check_frames,
    check_growth,
    check_segments,
    check_stability,
    first_failure,
    frame_counts,
    frame_delta,
)
from rtctl.tools.soak.procstats import Sampler, sample
from rtctl.tools.soak.report import write_report
from rtctl.tools.soak.trend import growth, slope_per_hour
from rtctl.tools.soak.windows import contiguity, windows

from support import CONFIG, wait_for

MB = 1e6
PERIOD = 0.0025
BOUNDS = {"rss_mb_per_hour": 10.0, "fds_per_hour": 5.0, "threads_per_hour": 1.0}


# ---------------------------------------------------------------------------------------------- samples
def process(pid: int, t0: float, seconds: float, rss_mb, every: float = 10.0, seed: int = 0) -> list[dict]:
    """Synthetic samples of one process started at ``t0``: rss_mb(age) MB with 0.3 MB of noise, flat fds
    and threads."""
    rng = np.random.default_rng(seed)
    out = []
    for age in np.arange(0.0, seconds, every):
        out.append({"t_s": t0 + age, "pid": pid, "rss_bytes": int((rss_mb(age) + rng.normal(0, 0.3)) * MB),
                    "fds": 12, "threads": 9, "cpu_s": 0.2 * age, "age_s": age})
    return out


def test_a_slope_is_per_hour_and_none_with_fewer_than_three_points():
    assert slope_per_hour([0, 60, 120, 180], [5, 6, 7, 8]) == pytest.approx(60.0)
    assert math.isnan(slope_per_hour([0, 60], [5, 6]))
    assert math.isnan(slope_per_hour([0, 60, 120], [5, None, 7]))


def test_a_planted_leak_of_1_mb_per_minute_is_caught():
    samples = process(100, 0.0, 3600, lambda age: 80 + age / 60)
    result = check_growth(samples, BOUNDS)
    assert not result["ok"]
    assert result["figures"]["rss_mb_per_hour"] == pytest.approx(60, rel=0.02)
    assert result["detail"].startswith("RSS grows ") and result["detail"].endswith(" MB/h > 10 MB/h")


def test_a_flat_process_passes():
    result = check_growth(process(100, 0.0, 3600, lambda age: 80), BOUNDS)
    assert result["ok"], result["detail"]
    assert abs(result["figures"]["rss_mb_per_hour"]) < 1


def test_a_restart_s_drop_does_not_hide_a_leak_in_the_next_process():
    before = process(100, 0.0, 1800, lambda age: 200)                        # big and flat
    after = process(200, 1800.0, 1800, lambda age: 100 + age / 60, seed=1)  # starts small, leaks
    samples = before + after
    overall = slope_per_hour([s["t_s"] for s in samples], [s["rss_bytes"] / MB for s in samples])
    assert overall < 0                                       # one fit over both sees memory falling
    assert growth(samples, "rss_bytes") / MB == pytest.approx(60, rel=0.05)
    result = check_growth(samples, BOUNDS)
    assert not result["ok"]
    assert [round(s["rss_mb_per_hour"]) for s in result["figures"]["segments"]] == [0, 60]


def test_a_fresh_process_s_first_ramp_is_left_out_as_warm_up():
    samples = process(100, 0.0, 900, lambda age: 20 + min(age, 60.0) * 1.5)   # +90 MB in its first minute
    assert not check_growth(samples, BOUNDS, skip_s=0)["ok"]
    assert check_growth(samples, dict(BOUNDS, warmup_s=120))["ok"]


def test_a_growth_bound_no_process_ran_long_enough_to_measure_fails():
    samples = process(100, 0.0, 40, lambda age: 80)             # 4 samples
    result = check_growth(samples, BOUNDS)
    assert not result["ok"] and "not measured" in result["detail"]


# ---------------------------------------------------------------------------------------------- sampler
ALLOCATOR = """
import sys
held = []
for line in sys.stdin:
    held.append("x" * 50_000_000)      # written, so resident
    print(len(held), flush=True)
"""


def test_sample_reads_this_process_and_none_for_one_that_is_gone():
    me = sample(os.getpid())
    assert me["rss_bytes"] > 10 * MB and me["threads"] >= 1 and me["fds"] >= 3 and me["cpu_s"] > 0
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    assert sample(child.pid) is None


def test_the_sampler_sees_a_real_child_s_rss_grow_and_follows_a_restart():
    child = subprocess.Popen([sys.executable, "-c", ALLOCATOR], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                             text=True)
    other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    sampler = Sampler(child.pid, every=0.02).start()
    try:
        assert wait_for(lambda: len(sampler.samples) >= 2, timeout=30)
        for i in range(1, 3):
            child.stdin.write("more\n")
            child.stdin.flush()
            assert child.stdout.readline().strip() == str(i)
        seen = len(sampler.samples)
        assert wait_for(lambda: len(sampler.samples) >= seen + 2, timeout=30)
        sampler.watch(other.pid)
        assert wait_for(lambda: sampler.samples[-1]["pid"] == other.pid, timeout=30)
    finally:
        sampler.stop()
        child.kill()
        other.kill()
        child.communicate()
        other.wait()
    mine = [s for s in sampler.samples if s["pid"] == child.pid]
    assert mine[-1]["rss_bytes"] - mine[0]["rss_bytes"] >= 90 * MB
    assert all(b["t_s"] > a["t_s"] for a, b in zip(sampler.samples, sampler.samples[1:]))


def test_a_sampler_watching_nothing_appends_nothing():
    sampler = Sampler(None, every=0.01).start()
    sampler.stop()
    assert sampler.samples == []


# ---------------------------------------------------------------------------------------------- windows
@pytest.fixture(scope="module")
def real_run(tmp_path_factory):
    """A 1 s simulated run of the paper's experiment recorded as MCAP, and its summary."""
    path = tmp_path_factory.mktemp("soak") / "run.mcap"
    cfg = load_run(CONFIG / "default.yaml", [f"telemetry.path={path}"])
    summary = runner.execute(runner.build(runner.with_overrides(cfg, 1.0)), log=lambda message: None)
    return open_recording(path), summary


def csv_recording(path: Path, k, *, state=None, error=0.0, wake_us=0.0):
    """A two-joint CSV recording of ticks ``k`` written by the telemetry writer, joint 1 off its reference by
    ``error`` rad, joint 2 on it; ``state`` and ``wake_us`` per row (default: run, on time)."""
    names = columns_for(2, ("wake_us", "compute_us", "state", "fault"))
    k = np.asarray(k)
    rows = np.zeros((k.size, len(names)))
    rows[:, 0] = k * PERIOD
    rows[:, names.index("q1_ref")] = 0.5
    rows[:, names.index("q1_meas")] = 0.5 - error
    rows[:, names.index("wake_us")] = wake_us
    rows[:, names.index("compute_us")] = 100.0
    rows[:, names.index("state")] = RUN if state is None else state
    with TelemetryWriter(path, names, 64) as writer:
        for row in rows:
            writer.block[writer.row] = row
            writer.advance()
    return open_recordings([path])


def test_windows_of_a_real_run_hold_its_ticks_and_together_its_rms(real_run):
    rec, summary = real_run
    result = windows(rec, 0.25)
    assert [w["rows"] for w in result] == [100] * 4
    assert [w["start_s"] for w in result] == [0.0, 0.25, 0.5, 0.75]
    assert all(w["skipped"] == 0 and w["late"] == 0 and w["run_rows"] == 100 for w in result)
    for j, joint in enumerate(summary["joints"]):          # the windows' RMS, pooled, is the loop's own figure
        pooled = math.sqrt(sum(w["rms"][j] ** 2 * w["run_rows"] for w in result) / 400)
        assert pooled == pytest.approx(joint["rms"], rel=1e-9)


def test_a_window_counts_only_rows_in_run_for_rms_and_wake_ups_past_a_period_as_late(tmp_path):
    state = np.where(np.arange(200) < 100, HOLD, RUN)
    wake = np.where(np.arange(200) % 10 == 0, 3000.0, 20.0)     # every 10th tick woke 3 ms late: past 2.5 ms
    rec = csv_recording(tmp_path / "t.csv", range(200), state=state, error=np.where(state == RUN, 1e-3, 0.1),
                        wake_us=wake)
    held, ran = windows(rec, 0.25, PERIOD)
    assert held["run_rows"] == 0 and math.isnan(held["rms"][0])
    assert ran["run_rows"] == 100
    assert ran["rms"] == [pytest.approx(1e-3), 0.0]
    assert held["late"] == ran["late"] == 10
    assert ran["wake_p50_us"] == 20.0 and ran["wake_max_us"] == 3000.0


def test_contiguity_finds_a_gap_planted_in_t_and_its_window_counts_it(tmp_path):
    k = [i for i in range(300) if not 140 <= i < 145]
    rec = csv_recording(tmp_path / "gap.csv", k)
    found = contiguity(rec, PERIOD)
    assert (found["rows"], found["missing"], found["lost"], found["duplicated"]) == (295, 5, 5, 0)
    assert found["gaps"] == [{"after_t": 139 * PERIOD, "ticks": 5, "skipped_by_loop": False}]
    assert found["from_start"] and not found["contiguous"]
    assert [w["skipped"] for w in windows(rec, 0.25, PERIOD)] == [0, 5, 0]


def test_a_tick_the_loop_skipped_itself_is_no_lost_row(tmp_path):
    k = [i for i in range(100) if i not in (50, 51, 52)]
    wake = np.where(np.asarray(k) == 53, 3.4 * PERIOD * 1e6, 20.0)   # tick 50 woke 3.4 periods late: ran as 53
    found = contiguity(csv_recording(tmp_path / "skip.csv", k, wake_us=wake), PERIOD)
    assert (found["missing"], found["skipped"], found["lost"]) == (3, 3, 0)
    assert found["contiguous"]


def test_contiguity_counts_repeated_ticks_and_a_late_start(tmp_path):
    found = contiguity(csv_recording(tmp_path / "dup.csv", [10, 11, 12, 12, 13]), PERIOD)
    assert found["duplicated"] == 1 and found["first_t"] == 10 * PERIOD
    assert not found["from_start"] and not found["contiguous"]


# ---------------------------------------------------------------------------------------------- invariants
def window(p99: float, rms: float = 1e-5, run_rows: int = 100) -> dict:
    return {"start_s": 0.0, "end_s": 10.0, "rows": 100, "wake_p50_us": p99 / 2, "wake_p99_us": p99,
            "wake_max_us": p99 * 2, "compute_p99_us": 300.0, "skipped": 0, "late": 0,
            "rms": [rms if run_rows else math.nan, 2 * rms if run_rows else math.nan], "run_rows": run_rows}


def test_stability_catches_a_p99_that_doubles():
    steady = [window(100.0)] * 9
    doubled = [window(100.0)] * 6 + [window(200.0)] * 3
    bounds = {"latency_ratio": 1.5, "rms_ratio": 1.5}
    assert check_stability(steady, bounds)["ok"]
    result = check_stability(doubled, bounds)
    assert not result["ok"] and result["figures"]["latency_ratio"] == pytest.approx(2.0)
    assert result["detail"].startswith("wake p99 last third / first third 2.00 > 1.5")


def test_stability_compares_rms_over_windows_in_run_and_bounds_p99_absolutely():
    worse = [window(100.0, 1e-5)] * 3 + [window(100.0, run_rows=0)] * 3 + [window(100.0, 3e-5)] * 3
    result = check_stability(worse, {"rms_ratio": 2.0})
    assert not result["ok"] and "joint 1 RMS" in result["detail"]
    assert result["figures"]["rms_ratio"] == [pytest.approx(3.0), pytest.approx(3.0)]
    spiky = [window(100.0)] * 4 + [window(900.0)] + [window(100.0)] * 4
    result = check_stability(spiky, {"wake_p99_us": 500.0})
    assert not result["ok"] and "in window 4" in result["detail"]


def test_check_events_names_the_first_failed_event_and_its_index():
    events = [{"index": 0, "at_s": 10.0, "kind": "hold", "ok": True, "detail": "held"},
              {"index": 1, "at_s": 20.0, "kind": "sigkill", "ok": False, "detail": "no restart within 30 s"},
              {"index": 2, "at_s": 30.0, "kind": "start", "ok": False, "detail": "refused"}]
    assert check_events(events[:1])["ok"]
    result = check_events(events)
    assert not result["ok"]
    assert result["detail"] == "event 1 (sigkill at 20 s): no restart within 30 s (1 more failed)"
    assert result["figures"]["first_failed"] == 1


def test_check_segments_allows_a_killed_tail_and_nothing_more(tmp_path):
    whole = contiguity(csv_recording(tmp_path / "a.csv", range(200)), PERIOD)
    killed = {"index": 1, "pid": 42, "contiguous": whole, "lost_rows": 100, "lost_allowed": 128}
    assert check_segments([{"index": 0, "pid": 41, "contiguous": whole, "lost_rows": 0}, killed])["ok"]
    result = check_segments([dict(killed, lost_rows=200)])
    assert not result["ok"] and result["detail"] == "segment 1 (pid 42): 200 rows lost, 128 allowed"
    gap = contiguity(csv_recording(tmp_path / "b.csv", [0, 1, 5]), PERIOD)
    assert "3 ticks missing" in check_segments([dict(killed, contiguous=gap)])["detail"]


# ---------------------------------------------------------------------------------------------- frames
SENT = {"sync": 4000, "rpdo1": 8000, "nmt": 6, "sdo": 84, "heartbeat": 200}


def test_frames_agree_when_every_kind_the_daemon_sent_was_received_as_often():
    result = check_frames([{"segment": 0, "sent": SENT, "received": dict(SENT)},
                           {"segment": 1, "sent": SENT, "received": dict(SENT)}])
    assert result["ok"], result["detail"]
    assert result["figures"]["kinds"]["sync"] == {"sent": 8000, "received": 8000}
    assert result["figures"]["compared"] == [0, 1] and result["figures"]["mismatches"] == []


def test_a_frame_lost_fails_frames_naming_the_segment_the_kind_and_both_counts():
    lost = dict(SENT, rpdo1=7999)
    result = check_frames([{"segment": 0, "sent": SENT, "received": dict(SENT)},
                           {"segment": 3, "sent": SENT, "received": lost}])
    assert not result["ok"]
    assert result["detail"] == "segment 3: rpdo1: the daemon sent 8000, the drives received 7999"
    assert result["figures"]["kinds"]["rpdo1"] == {"sent": 16000, "received": 15999}


def test_a_mismatch_says_when_the_drives_counts_were_still_changing_when_read():
    behind = {"segment": 3, "sent": SENT, "received": dict(SENT, sync=3000), "settled": False}
    result = check_frames([behind])
    assert result["detail"] == ("segment 3: sync: the daemon sent 4000, the drives received 3000 (their counts "
                                "were still changing when read after it ended)")


def test_a_kind_only_one_side_counted_is_a_mismatch_against_zero():
    result = check_frames([{"segment": 2, "sent": {"command": 10}, "received": {"command": 10, "zero": 1}}])
    assert not result["ok"] and result["detail"] == "segment 2: zero: the daemon sent 0, the drives received 1"


def test_segments_not_compared_are_listed_with_their_reason_never_skipped_silently():
    result = check_frames([{"segment": 0, "sent": SENT, "received": dict(SENT)},
                           {"segment": 1, "not_compared": "SIGKILLed: no summary"}])
    assert result["ok"]
    assert result["detail"].endswith("; not compared: segment 1 (SIGKILLed: no summary)")
    assert result["figures"]["not_compared"] == [{"segment": 1, "reason": "SIGKILLed: no summary"}]


def test_frames_fail_when_no_segment_could_be_compared():
    result = check_frames([{"segment": 0, "not_compared": "set-up failed (exit 3): no summary"}])
    assert not result["ok"] and result["detail"].startswith("no segment could be compared")


def test_frames_are_not_applicable_on_real_drives():
    result = check_frames(None)
    assert result["ok"] and "not applicable" in result["detail"] and not result["figures"]["applicable"]


def test_frame_counts_strip_their_prefix_and_a_delta_counts_what_grew():
    counters = {"sent_sync": 5, "send_failed": 1, "own": 9, "sent_rpdo1": 10}
    assert frame_counts(counters, "sent_") == {"sync": 5, "rpdo1": 10}
    assert frame_delta({"sync": 12, "nmt": 2, "sdo": 4}, {"sync": 5, "sdo": 4}) == {"nmt": 2, "sync": 7}


def test_first_failure_is_the_first_failed_invariant_s_name_and_detail():
    passed = check_events([])
    failed = check_growth(process(100, 0.0, 3600, lambda age: 80 + age / 60), BOUNDS)
    assert first_failure([passed]) is None
    assert first_failure([passed, failed, check_events([{"ok": False}])]) == f"growth: {failed['detail']}"


# ---------------------------------------------------------------------------------------------- report
def test_write_report_writes_json_that_loads_and_a_page_naming_the_first_failure(real_run, tmp_path):
    rec, _ = real_run
    wins = windows(rec, 0.25)
    for w in wins:
        w["segment"], w["soak_s"] = 0, 2.0 + w["start_s"]
    samples = process(100, 0.0, 600, lambda age: 80 + age / 60) + process(101, 600.0, 600, lambda age: 80)
    events = [{"index": 0, "at_s": 300.0, "kind": "sigkill", "params": {}, "expect": {"restart_within_s": 30.0},
               "observed": {"restarted": True}, "reaction_s": 4.2, "ok": True, "detail": "restarted"}]
    segments = [{"index": 0, "pid": 100, "started_s": 0.0, "ended_s": 600.0, "exit_code": -9,
                 "files": [Path(rec.paths[0])], "rows": 400, "lost_rows": 0, "lost_allowed": 128,
                 "contiguous": contiguity(rec)},
                {"index": 1, "pid": 101, "started_s": 600.0, "ended_s": 1200.0, "exit_code": 0, "files": [],
                 "rows": 0, "lost_rows": None, "lost_allowed": 0, "contiguous": False}]
    frames = check_frames([{"segment": 0, "not_compared": "SIGKILLed: no summary"},
                           {"segment": 1, "sent": {"command": 9}, "received": {"command": 8}}])
    invariants = [check_events(events), check_growth(samples, BOUNDS), check_stability(wins, {"latency_ratio": 2}),
                  check_segments(segments), frames]
    result = {"campaign": "leaky", "started_utc": "2026-01-01T00:00:00Z", "duration_s": 1200.0, "wall_s": math.inf,
              "interrupted": False, "events": events, "segments": segments, "samples": samples, "windows": wins,
              "invariants": invariants, "ok": False, "first_failure": first_failure(invariants),
              "ratio": np.float64(math.nan)}
    written = write_report(result, tmp_path / "out")
    assert [p.name for p in written[:2]] == ["report.json", "report.md"]
    back = json.loads((tmp_path / "out" / "report.json").read_text())
    assert back["wall_s"] is None and back["ratio"] is None and back["segments"][0]["files"] == [rec.paths[0]]
    assert back["first_failure"].startswith("growth: RSS grows")
    page = (tmp_path / "out" / "report.md").read_text()
    assert f"**FAIL: {result['first_failure']}**" in page
    for heading in ("## Invariants", "## Events", "## Run segments", "## Frames sent and received", "## Windows",
                    "## Memory, open files, threads"):
        assert heading in page
    assert "| command | 9 | 8 | NO |" in page and "- segment 0: SIGKILLed: no summary" in page
    pngs = [p for p in written if p.suffix == ".png"]
    assert sorted(p.stem for p in pngs) == ["events", "latency", "resources", "rms"]
    assert all(f"]({p.name})" in page and p.read_bytes().startswith(b"\x89PNG") for p in pngs)
