"""Recordings: MCAP files that the mcap library and Foxglove read, every channel round-tripped, complete
after rotation, readable after SIGKILL; exported to today's CSV byte for byte; record-info."""
from __future__ import annotations

import json
import os
import signal
import struct
import subprocess

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader

from rtctl.model.errors import ConfigError, RtctlError
from rtctl.runtime import runner
from rtctl.runtime.config import load_run
from rtctl.runtime.mcapfile import McapEncoder, topics_for
from rtctl.runtime.recording import open_recording, open_recordings
from rtctl.runtime.telemetry import TelemetryWriter
from rtctl.tools.export import export, format_info, info

from support import CONFIG, RTCTL, wait_for

TIMING = ("wake_us", "compute_us")          # the only columns two runs of the same config may differ in


def simulated_run(path, *overrides, duration=0.5) -> dict:
    cfg = load_run(CONFIG / "default.yaml", [f"telemetry.path={path}", *overrides])
    return runner.execute(runner.build(runner.with_overrides(cfg, duration)), log=lambda message: None)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A half-second run of the paper's experiment recorded as MCAP, and its summary."""
    path = tmp_path_factory.mktemp("rec") / "run.mcap"
    summary = simulated_run(path)
    return path, summary


def decoded_messages(path) -> dict[str, list[tuple[int, int, tuple[float, ...]]]]:
    """Every message of every channel as the mcap library reads it (through the file's index), each
    decoded by its ros2msg schema: a CDR header, then float64 fields."""
    out = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            fields = schema.data.decode().split()
            assert fields[::2] == ["float64"] * (len(fields) // 2)
            assert message.data[:4] == b"\x00\x01\x00\x00"          # CDR, little endian
            values = struct.unpack(f"<{len(fields) // 2}d", message.data[4:])
            out.setdefault(channel.topic, []).append((message.log_time, message.sequence, values))
    return out


def test_a_run_records_one_channel_per_concern(recorded):
    path, _ = recorded
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    topics = sorted(c.topic for c in summary.channels.values())
    assert topics == ["/rtctl/controller", "/rtctl/joint_state", "/rtctl/lifecycle", "/rtctl/timing",
                      "/rtctl/torque"]          # the simulated plant has no drive feedback: no /rtctl/drive
    assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
    assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
    assert set(summary.statistics.channel_message_counts.values()) == {200}     # 0.5 s at 2.5 ms


def test_every_channel_read_by_the_mcap_library_round_trips_the_rows(recorded):
    path, _ = recorded
    rec = open_recording(path)
    messages = decoded_messages(path)
    for topic, fields in rec.topics.items():
        got = np.array([values for _, _, values in messages[topic]])
        want = np.column_stack([rec.column(name) for name in fields])
        np.testing.assert_array_equal(got, want, err_msg=topic)
        assert [seq for _, seq, _ in messages[topic]] == list(range(len(got)))
        logs = np.array([log for log, _, _ in messages[topic]])
        np.testing.assert_array_equal(np.diff(logs), 2_500_000)     # ns: the ticks' run time


def test_the_run_s_metadata_summary_and_config_travel_in_the_file(recorded):
    path, summary = recorded
    rec = open_recording(path)
    assert rec.complete
    assert rec.run["robot"] == "arm_a" and rec.run["controller"] == "dnbs" and rec.run["period_s"] == 0.0025
    assert rec.run["torque_limit"] == [150.0, 15.0]
    assert rec.summary["joints"][0]["rms"] == summary["joints"][0]["rms"]
    config = yaml.safe_load(rec.attachments["config.yaml"])
    assert config["robot"]["name"] == "arm_a" and config["loop"]["period"] == 0.0025


def test_the_dnbs_internals_are_recorded_per_joint(recorded):
    rec = open_recording(recorded[0])
    for j in (1, 2):
        np.testing.assert_array_equal(rec.column(f"dnbs{j}_e1"), rec.column(f"q{j}_ref") - rec.column(f"q{j}_meas"))
        alpha = rec.column(f"dnbs{j}_alpha")
        np.testing.assert_allclose(rec.column(f"dnbs{j}_e2"), alpha - rec.column(f"dq{j}_meas"))
        assert np.all(np.isfinite(alpha)) and np.any(alpha != 0.0)
        assert np.all(rec.column(f"dnbs{j}_w1_norm") > 0.0)
        # the default profile's u has the constant node and tanh(c alpha)^3 (docs/dnbs.md): both named
        assert np.all(np.isfinite(rec.column(f"dnbs{j}_u_bias")))
        assert np.all(np.isfinite(rec.column(f"dnbs{j}_friction")))


def test_a_controller_without_internals_records_no_controller_channel(tmp_path):
    path = tmp_path / "pid.mcap"
    simulated_run(path, f"controller={CONFIG / 'controllers/pid.yaml'}", duration=0.1)
    rec = open_recording(path)
    assert "/rtctl/controller" not in rec.topics
    assert not any(c.startswith("dnbs") for c in rec.columns)


def test_mcap_and_csv_record_the_same_rows_of_the_same_run(recorded, tmp_path):
    simulated_run(tmp_path / "run.csv")
    mcap, csv = open_recording(recorded[0]), open_recording(tmp_path / "run.csv")
    assert mcap.columns == csv.columns
    same = [i for i, c in enumerate(csv.columns) if c not in TIMING]
    np.testing.assert_array_equal(mcap.rows[:, same], csv.rows[:, same])


def test_export_to_csv_is_byte_for_byte_what_the_csv_writer_writes(recorded, tmp_path):
    rows = open_recording(recorded[0])
    names = rows.columns
    csv_path, mcap_path = tmp_path / "w.csv", tmp_path / "w.mcap"
    topics = topics_for(names, [(t, "rtctl/msg/T", f[1:], {}) for t, f in rows.topics.items()])
    for path, encoder in ((csv_path, None), (mcap_path, McapEncoder(names, topics, run={}, chunk_rows=64))):
        with TelemetryWriter(path, names, 64, encoder=encoder) as writer:
            for values in rows.rows:
                writer.block[writer.row] = values
                writer.advance()
    exported = export(open_recording(mcap_path), str(tmp_path / "exported.csv"), "csv")
    assert open(exported, "rb").read() == csv_path.read_bytes()


def test_export_never_overwrites_a_file(recorded, tmp_path):
    out = tmp_path / "taken.csv"
    out.write_text("keep me")
    with pytest.raises(ConfigError, match="taken.csv: something is already there"):
        export(open_recording(recorded[0]), str(out), "csv")
    assert out.read_text() == "keep me"


def test_export_to_parquet_keeps_the_columns_and_the_run(recorded, tmp_path):
    pq = pytest.importorskip("pyarrow.parquet")
    rec = open_recording(recorded[0])
    table = pq.read_table(export(rec, str(tmp_path / "run.parquet"), "parquet"))
    assert table.column_names == rec.columns
    np.testing.assert_array_equal(table.column("q2_meas").to_numpy(), rec.column("q2_meas"))
    assert json.loads(table.schema.metadata[b"rtctl.run"])["robot"] == "arm_a"


def test_rotated_mcap_files_are_each_complete_and_the_rows_run_on(tmp_path):
    pattern = tmp_path / "tel-%Y%m%d.mcap"
    simulated_run(pattern, "telemetry.rotate_seconds=0.5", "telemetry.chunk_rows=50", "telemetry.keep=3",
                  duration=2.0)
    names = sorted(os.listdir(tmp_path), key=lambda n: (len(n), n))
    assert len(names) == 3                                   # keep: the oldest of 4 deleted
    for name in names:                                       # each has its summary: the index reader opens it
        with open(tmp_path / name, "rb") as f:
            stats = make_reader(f).get_summary().statistics
        assert stats.message_count == 200 * 5
    rec = open_recordings([tmp_path / n for n in names])
    k = np.rint(rec.column("t") / 0.0025)
    np.testing.assert_array_equal(k, np.arange(200, 800))    # the last 1.5 s, every tick once
    assert rec.summary is not None and rec.summary["ticks"] == 800    # the summary is in the last file


def test_a_recording_cut_by_sigkill_is_readable_up_to_its_last_flushed_chunk(tmp_path):
    path = tmp_path / "killed.mcap"
    cmd = [*RTCTL, "run", str(CONFIG / "default.yaml"), "--duration", "inf", "--set", "driver.backend=analytic",
           "--set", "telemetry.chunk_rows=100", "--telemetry", str(path)]
    proc = subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert wait_for(lambda: proc.poll() is None and path.exists() and path.stat().st_size > 200_000,
                        timeout=120.0, poll=0.01), proc.poll() is None or proc.stderr.read()
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.communicate(timeout=60)
    assert proc.returncode == -signal.SIGKILL
    rec = open_recording(path)
    assert not rec.complete and rec.summary is None
    n = rec.rows.shape[0]
    assert n > 0 and n % 100 == 0                            # whole chunks only
    np.testing.assert_array_equal(np.rint(rec.column("t") / 0.0025), np.arange(n))
    # the mcap library's own scan reads the same messages, up to where the file ends
    seen = 0
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f).records:
                seen += type(record).__name__ == "Message"
        except Exception:       # noqa: BLE001 -- the record the kill cut in half
            pass
    assert seen == n * len(rec.topics)


def test_record_info_names_channels_rows_duration_and_a_cut_short_file(recorded, tmp_path):
    text = format_info(info(open_recording(recorded[0])))
    assert "rows: 200 ticks of 2.5 ms, 0.500 s" in text
    assert "/rtctl/joint_state (10 fields)" in text and "faults: none" in text
    data = open(recorded[0], "rb").read()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:len(data) // 2])
    text = format_info(info(open_recording(cut)))
    assert "cut short" in text


def test_a_file_that_is_no_recording_is_one_line_naming_it(tmp_path):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"\x89MCAP0\r\n" + b"\xff" * 40)
    with pytest.raises(RtctlError, match="bad.mcap"):
        open_recording(bad)
    with pytest.raises(RtctlError, match="missing.mcap"):
        open_recording(tmp_path / "missing.mcap")


def test_the_cli_exports_and_describes_a_recording(recorded, tmp_path):
    out = tmp_path / "run.csv"
    done = subprocess.run([*RTCTL, "export", str(recorded[0]), "--csv", "--out", str(out)],
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert out.read_text().startswith("t,q1_ref,q1_meas,dq1_meas,q1_true,dq1_true,tau1_cmd,tau1,q2_ref")
    again = subprocess.run([*RTCTL, "export", str(recorded[0]), "--csv", "--out", str(out)],
                           capture_output=True, text=True)
    assert again.returncode == 2 and again.stderr.count("\n") == 1 and "never overwrites" in again.stderr
    shown = subprocess.run([*RTCTL, "record-info", str(recorded[0]), "--json"], capture_output=True, text=True)
    assert shown.returncode == 0 and json.loads(shown.stdout)["rows"] == 200
