"""rtctl soak: campaigns load and expand as written, bad ones are refused naming the key; end to end, a real
daemon against real emulated drives: a wrong expectation fails the soak naming the event, and a daemon that leaks
or skips a stop (a build made here, by a sitecustomize on its PYTHONPATH) fails the invariant that catches it."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import textwrap
from pathlib import Path

import pytest

from rtctl.model.errors import ConfigError
from rtctl.tools.soak.campaign import load_campaign, schedule

from support import CONFIG, RTCTL

SOAK = CONFIG / "soak"


def campaign_file(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "campaign.yaml"
    path.write_text(textwrap.dedent(text).replace("RUN", str(SOAK / "arm_cia402.yaml")))
    return path


def test_the_shipped_campaigns_load_and_the_ci_one_has_every_kind_of_event_the_ci_needs():
    kinds = set()
    for name in ("ci", "rig_1h", "real_drives"):
        campaign, _ = load_campaign(SOAK / f"{name}.yaml")
        kinds |= {p.event.do for p in schedule(campaign)} if name == "ci" else set()
    assert {"start", "stop", "move", "reset", "restart", "sigkill", "sigterm", "cpu_hog", "stall", "emcy", "jump",
            "stop_heartbeat"} <= kinds


def test_the_schedule_repeats_and_its_jitter_is_the_seed_s(tmp_path):
    text = """
        name: t
        run: RUN
        duration: 100
        seed: {seed}
        repeat_every: 30
        events:
          - {{do: hold, at: 5, jitter: 10}}
          - {{do: start, at: 1}}
    """
    plans = [schedule(load_campaign(campaign_file(tmp_path, text.format(seed=s)))[0]) for s in (4, 4, 5)]
    assert [round(p.at, 6) for p in plans[0]] == [round(p.at, 6) for p in plans[1]]
    assert [p.at for p in plans[0]] != [p.at for p in plans[2]]
    assert [p.event.do for p in plans[0]][:2] == ["start", "hold"] and len(plans[0]) == 8     # 4 cycles in 100 s
    assert all(5 <= p.at % 30 <= 15 for p in plans[0] if p.event.do == "hold")


def test_a_drive_fault_on_real_drives_is_refused_naming_the_event(tmp_path):
    path = campaign_file(tmp_path, """
        name: t
        run: RUN
        drives: bus
        duration: 60
        events: [{do: start, at: 1}, {do: emcy, at: 5}]
    """)
    with pytest.raises(ConfigError, match=r"events\[1\]\.do: emcy injects a fault .* emulated drives"):
        load_campaign(path)


def test_an_event_past_the_duration_is_refused(tmp_path):
    path = campaign_file(tmp_path, """
        name: t
        run: RUN
        duration: 10
        events: [{do: start, at: 12}]
    """)
    with pytest.raises(ConfigError, match=r"events\[0\]\.at: 12 s .* past the soak's duration"):
        load_campaign(path)


def test_an_unknown_expectation_is_refused_naming_its_key(tmp_path):
    path = campaign_file(tmp_path, """
        name: t
        run: RUN
        duration: 10
        events: [{do: start, at: 1, expect: {state: flying}}]
    """)
    with pytest.raises(ConfigError, match=r"events\[0\]\.expect\.state"):
        load_campaign(path)


def test_a_bus_that_would_leave_the_machine_is_refused(tmp_path):
    from rtctl.tools.soak.run import soak
    path = campaign_file(tmp_path, """
        name: t
        run: RUN
        duration: 10
        overrides: ["driver.bus.channel=239.74.163.2"]
        events: [{do: start, at: 1}]
    """)
    with pytest.raises(ConfigError, match="interface-local IPv6 group"):
        soak(path, tmp_path / "out", log=lambda line: None)


def test_fault_injection_on_a_bus_that_may_reach_real_drives_is_refused_before_anything_starts(tmp_path):
    from rtctl.tools.soak.run import soak
    path = campaign_file(tmp_path, """
        name: t
        run: RUN
        duration: 10
        overrides: ["driver.bus.interface=socketcan", "driver.bus.channel=can0"]
        events: [{do: emcy, at: 1, joint: 1}]
    """)
    result = soak(path, tmp_path / "out", log=lambda line: None)
    setup = result["invariants"][0]
    assert not result["ok"] and setup["name"] == "setup"
    assert setup["detail"].startswith("driver.bus: socketcan can0: a campaign with drives: emulate injects faults")
    assert result["segments"] == []


# ------------------------------------------------------------------------------------------ end to end

def run_soak(tmp_path: Path, campaign: Path, env: dict | None = None) -> tuple[subprocess.CompletedProcess, dict]:
    out = tmp_path / "report"
    done = subprocess.run([*RTCTL, "soak", str(campaign), "--out", str(out)], capture_output=True, text=True,
                          timeout=600, env=env)
    return done, json.loads((out / "report.json").read_text())


SHORT = """
    name: short
    run: RUN
    duration: 24
    window: 4
    sample_every: 0.5
    restart_sec: 0.5
    bounds: {{rss_mb_per_hour: 2000, fds_per_hour: 1000, threads_per_hour: 1000, latency_ratio: 20, rms_ratio: 20,
              warmup: 2}}
    events:
      - {{do: start, at: 1, expect: {{state: run, within: 8000}}}}
      - {{do: emcy, at: 12, joint: 2, expect: {{state: {state}, fault: driver_fault, within: 80}}}}
      - {{do: restart, at: 14, expect: {{exit: 1, restart_state: hold}}}}
"""


def test_a_wrong_expected_outcome_fails_the_soak_and_names_the_event(tmp_path):
    done, report = run_soak(tmp_path, campaign_file(tmp_path, SHORT.format(state="run")))   # it faults: state fault
    assert done.returncode == 1, done.stderr
    assert "soak failed: events: event 1 (emcy" in done.stderr
    assert "state fault (expected run)" in done.stderr
    by_name = {i["name"]: i for i in report["invariants"]}
    assert not by_name["events"]["ok"]
    assert by_name["segments"]["ok"] and by_name["torque_off"]["ok"] and by_name["drives"]["ok"], report
    # both processes exited with a summary: every frame each sent, the drives received, per kind
    assert by_name["frames"]["ok"] and by_name["frames"]["figures"]["compared"] == [0, 1], by_name["frames"]
    assert set(by_name["frames"]["figures"]["kinds"]) == {"nmt", "sdo", "sync", "rpdo1", "heartbeat"}
    assert [e["ok"] for e in report["events"]] == [True, False, True]
    assert len(report["segments"]) == 2 and report["segments"][0]["exit_code"] == 1


def test_sigterm_ends_the_soak_early_with_the_report_of_what_ran_and_its_processes_stopped(tmp_path):
    """A soak in the background has SIGINT ignored (as a shell starts it there); SIGTERM is how it is
    stopped then, and it must leave no daemon running."""
    out = tmp_path / "report"
    soak = subprocess.Popen([*RTCTL, "soak", str(campaign_file(tmp_path, SHORT.format(state="fault"))), "--out",
                             str(out)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    for line in soak.stdout:                    # the first event played: a daemon runs
        if "start" in line:
            break
    soak.send_signal(signal.SIGTERM)
    rest = soak.communicate(timeout=120)[0]
    assert soak.returncode == 130 and "soak interrupted: the report covers what ran" in rest, rest
    report = json.loads((out / "report.json").read_text())
    assert report["interrupted"] and not report["ok"]
    assert report["segments"] and all(seg["ended_s"] is not None for seg in report["segments"])
    for seg in report["segments"]:
        with pytest.raises(ProcessLookupError):
            os.kill(seg["pid"], 0)


def test_a_stall_of_the_daemon_is_ridden_through_without_a_race_to_catch_up(tmp_path):
    """SIGSTOP for 150 ms while the arm runs (the VM stalls a soak met: 60-146 ms, each then a speed_limit fault):
    the emulated arm waits with its SYNCs, and the reference waits for it: the run goes on."""
    done, report = run_soak(tmp_path, campaign_file(tmp_path, """
        name: stall
        run: RUN
        duration: 16
        window: 4
        sample_every: 0.5
        restart_sec: 0.5
        bounds: {rss_mb_per_hour: 2000, fds_per_hour: 1000, threads_per_hour: 1000, latency_ratio: 1000,
                 rms_ratio: 1000, warmup: 2}
        events:
          - {do: start, at: 1, expect: {state: run, within: 8000}}
          - {do: stall, at: 10, duration: 0.15, expect: {state: run, within: 1200, throughout: true}}
    """))
    assert [e["ok"] for e in report["events"]] == [True, True], report["events"]
    assert done.returncode == 0, done.stderr


def test_the_mit_campaign_passes(tmp_path):
    """The MIT protocol's shipped campaign (CiA 402's, config/soak/ci.yaml, runs in .ci/run)."""
    done, report = run_soak(tmp_path, SOAK / "ci_mit.yaml")
    assert done.returncode == 0, (done.stderr, [i for i in report["invariants"] if not i["ok"]])
    assert report["ok"] and report["first_failure"] is None
    assert [e["kind"] for e in report["events"] if e["ok"]] == ["start", "hold", "stop_replying", "restart", "start",
                                                                "sigkill"]
    assert "**PASS**" in (tmp_path / "report" / "report.md").read_text()
    frames = next(i for i in report["invariants"] if i["name"] == "frames")["figures"]
    assert frames["compared"] == [0, 2]
    assert frames["not_compared"] == [{"segment": 1, "reason": "SIGKILLed: no summary"}]


def sabotaged_env(tmp_path: Path, code: str) -> dict:
    """The environment of a daemon build that misbehaves: a sitecustomize, on PYTHONPATH, that changes the
    daemon (``rtctl run`` only; the emulator and the harness are left alone) before it starts."""
    site = tmp_path / "site"
    site.mkdir()
    (site / "sitecustomize.py").write_text("import sys\nif 'run' in sys.argv[1:3]:\n" + textwrap.indent(
        textwrap.dedent(code), "    "))
    return dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(site), os.environ.get("PYTHONPATH")])))


def test_a_daemon_that_leaks_memory_fails_the_growth_invariant(tmp_path):
    leak = """
        import threading, time
        kept = []
        def leak():
            while True:
                kept.append(bytearray(2_000_000))      # 2 MB every 0.1 s, touched: resident
                time.sleep(0.1)
        threading.Thread(target=leak, daemon=True).start()
    """
    text = SHORT.format(state="fault").replace("rss_mb_per_hour: 2000", "rss_mb_per_hour: 200")
    done, report = run_soak(tmp_path, campaign_file(tmp_path, text), sabotaged_env(tmp_path, leak))
    assert done.returncode == 1
    assert "soak failed: growth: RSS" in done.stderr, done.stderr


def test_a_daemon_that_skips_the_stop_fails_the_torque_off_invariant(tmp_path):
    skip = """
        import rtctl.drivers.can.cia402.master as m
        m.CanServo._disable = lambda self: None       # the safe stop sends nothing to the drives
    """
    done, report = run_soak(tmp_path, campaign_file(tmp_path, SHORT.format(state="fault")),
                            sabotaged_env(tmp_path, skip))
    assert done.returncode == 1
    by_name = {i["name"]: i for i in report["invariants"]}
    # the daemon's own rows show the torque still applied in state fault
    assert not by_name["torque_off"]["ok"] and "rows with torque in state stopped/fault" in \
        by_name["torque_off"]["detail"]


def test_a_daemon_that_sends_a_frame_it_does_not_count_fails_the_frames_invariant(tmp_path):
    uncounted = """
        import can
        import rtctl.drivers.can.cia402.master as m
        from rtctl.drivers.can.cia402 import codec as co
        teardown = m.CanServo._teardown
        def teardown_and_one_more(self):
            if self.bus is not None and self._addressed:     # one heartbeat more, past the master's counters
                can_id, data = co.heartbeat(self.options.master_node, co.OPERATIONAL)
                self.bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))
            teardown(self)
        m.CanServo._teardown = teardown_and_one_more
    """
    done, report = run_soak(tmp_path, campaign_file(tmp_path, SHORT.format(state="fault")),
                            sabotaged_env(tmp_path, uncounted))
    assert done.returncode == 1
    frames = next(i for i in report["invariants"] if i["name"] == "frames")
    assert not frames["ok"] and frames["detail"].startswith("segment 0: heartbeat: the daemon sent "), frames
    sent, received = (frames["figures"]["mismatches"][0][k] for k in ("sent", "received"))
    assert received == sent + 1
