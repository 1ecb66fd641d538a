"""rtctl plot and rtctl report: the figures and the page of a recording made by a real run."""
from __future__ import annotations

import json
import shlex
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rtctl.runtime.recording import open_recording
from rtctl.runtime.telemetry import read_telemetry
from rtctl.tools.plot import MAX_POINTS, envelope, plot_recording
from rtctl.tools.report import write_report

from support import REPO, RTCTL

PNG = b"\x89PNG\r\n\x1a\n"
DNBS_PROBES = ("alpha", "e1", "e2", "w1_norm", "w2_norm", "u_bias", "friction")


def rtctl(*args: str, cwd: Path = REPO) -> subprocess.CompletedProcess:
    return subprocess.run([*RTCTL, *args], cwd=cwd, capture_output=True, text=True, timeout=600)


def recorded(folder: Path, name: str, *args: str, code: int = 0) -> Path:
    """The recording (and beside it the summary, name.json) of a 2 s `rtctl run`."""
    path = folder / name
    result = rtctl("run", "--duration", "2", "--telemetry", str(path), "--summary-json",
                   str(path.with_suffix(".json")), *args)
    assert result.returncode == code, result.stderr
    return path


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, Path]:
    """The paper's experiment (DNBS) as MCAP; PID as CSV (no run metadata, no summary, no DNBS
    columns); a run whose tracking-error bound faults at once, stopped under feedback (SS1)."""
    folder = tmp_path_factory.mktemp("runs")
    return {"dnbs": recorded(folder, "dnbs.mcap"),
            "pid": recorded(folder, "pid.csv", "--set", "controller=config/controllers/pid.yaml"),
            "fault": recorded(folder, "fault.mcap", "--set", "watchdogs.max_tracking_error=[0.000001,0.000001]",
                              "--set", "safe_stop.on_fault=ss1", code=1)}


def png_size(path: Path) -> tuple[int, int]:
    """Width and height from a PNG's IHDR chunk; fails for a file that is not a PNG."""
    data = path.read_bytes()
    assert data[:8] == PNG, f"{path} is not a PNG"
    return struct.unpack(">II", data[16:24])


def with_dnbs_columns(csv_path: Path, out: Path) -> Path:
    """The CSV with the DNBS controller's documented internals appended (dnbs{i}_alpha ...): what a
    DNBS run's CSV holds, for a plot that must find them."""
    columns, rows = read_telemetry(csv_path)
    n = sum(1 for c in columns if c.startswith("q") and c.endswith("_ref"))
    extra = [f"dnbs{i}_{p}" for i in range(1, n + 1) for p in DNBS_PROBES]
    velocity = [rows[:, columns.index(f"dq{i}_meas")] for i in range(1, n + 1) for _ in DNBS_PROBES]
    values = np.column_stack([rows, *velocity])
    out.write_text(",".join(columns + extra) + "\n" + "".join(",".join(map(repr, r)) + "\n" for r in values.tolist()))
    return out


# ------------------------------------------------------------------------------------------------- plot
def test_plot_draws_position_error_torque_timing_and_what_dnbs_learned_as_pngs(runs, tmp_path):
    written = plot_recording(open_recording(runs["dnbs"]), tmp_path / "figures")
    assert [p.name for p in written] == ["position.png", "error.png", "torque.png", "timing.png", "dnbs.png"]
    for path in written:
        width, height = png_size(path)
        assert width >= 800 and height >= 300, path
        assert path.stat().st_size > 10_000, path       # drawn lines, not an empty frame


def test_a_recording_without_dnbs_columns_has_no_dnbs_figure(runs, tmp_path):
    rec = open_recording(runs["pid"])
    assert not any(c.startswith("dnbs") for c in rec.columns)
    names = [p.name for p in plot_recording(rec, tmp_path)]
    assert "dnbs.png" not in names and "position.png" in names


def test_a_csv_with_the_dnbs_columns_has_the_dnbs_figure(runs, tmp_path):
    csv = with_dnbs_columns(runs["pid"], tmp_path / "with_dnbs.csv")
    assert "dnbs.png" in [p.name for p in plot_recording(open_recording(csv), tmp_path / "figures")]


def test_a_run_that_stays_in_state_run_has_no_state_figure(runs, tmp_path):
    assert "state.png" not in [p.name for p in plot_recording(open_recording(runs["pid"]), tmp_path)]


def test_a_run_that_faulted_has_the_state_figure(runs, tmp_path):
    png_size(next(p for p in plot_recording(open_recording(runs["fault"]), tmp_path) if p.name == "state.png"))


def test_the_envelope_of_a_long_series_is_bounded_and_keeps_its_extremes_in_time_order():
    t = np.arange(2_000_003) * 0.0025
    y = np.sin(t)
    y[1_234_567], y[7] = 5.0, -5.0                       # one-tick spikes
    y[100:200] = np.nan
    te, ye = envelope(t, y)
    assert ye.size <= MAX_POINTS + 2_000_003 // (MAX_POINTS // 2) + 1
    assert np.nanmax(ye) == 5.0 and np.nanmin(ye) == -5.0
    assert np.all(np.diff(te) > 0)


def test_a_short_series_is_drawn_as_it_is():
    t = np.arange(10.0)
    assert envelope(t, t * 2)[1].tolist() == (t * 2).tolist()


# ------------------------------------------------------------------------------------------------- report
def test_the_markdown_report_has_the_table_beside_the_papers_and_links_its_figures(runs, tmp_path):
    page = tmp_path / "run.md"
    written = write_report(open_recording(runs["dnbs"]), page)
    text = page.read_text()
    summary = json.loads(runs["dnbs"].with_suffix(".json").read_text())
    assert "4.1611e-05" in text and "1.3000e-03" in text                     # the paper's Table 1
    assert f"| 1 | {summary['joints'][0]['rms']:.4e} |" in text                # the run's own, beside it
    assert "robot: arm_a" in text and "controller: dnbs" in text and "trajectory: paper" in text
    assert "duration: 2 s" in text and "clock: simulated" in text
    links = [line[line.index("](") + 2:-1] for line in text.splitlines() if line.startswith("![")]
    assert links == [f"run-figures/{p.name}" for p in written[1:]]
    assert "run-figures/position.png" in links and all((tmp_path / link).is_file() for link in links)


def test_the_html_report_is_one_file_with_its_figures_embedded(runs, tmp_path):
    page = tmp_path / "run.html"
    assert write_report(open_recording(runs["dnbs"]), page) == [page]
    text = page.read_text()
    assert text.startswith("<!DOCTYPE html>") and "4.1611e-05" in text
    assert text.count('src="data:image/png;base64,') == 5
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.html"]


def test_without_a_summary_the_table_is_computed_from_the_rows_in_state_run(runs, tmp_path):
    page = tmp_path / "pid.md"
    write_report(open_recording(runs["pid"]), page)
    text = page.read_text()
    assert "Computed from the 800 rows in state run" in text
    for i, joint in enumerate(json.loads(runs["pid"].with_suffix(".json").read_text())["joints"], start=1):
        assert f"| {i} | {joint['rms']:.4e} | {joint['ms']:.4e} |" in text          # as the loop counted it


def test_the_report_lists_a_fault_repeated_through_the_stop_on_one_line(runs, tmp_path):
    page = tmp_path / "fault.md"
    write_report(open_recording(runs["fault"]), page)
    faults = page.read_text().split("## Faults")[1].split("##")[0]
    lines = [line for line in faults.splitlines() if line.startswith("- ")]
    assert len(lines) == 1 and lines[0].startswith("- tracking_error on joint 1 at tick ")
    assert "times, the last at tick" in lines[0]


# ------------------------------------------------------------------------------------------------- CLI
def test_rtctl_plot_writes_into_a_folder_named_after_the_recording_and_prints_the_files(runs, tmp_path):
    csv = tmp_path / "run.csv"
    csv.write_bytes(runs["pid"].read_bytes())
    result = rtctl("plot", str(csv))
    assert result.returncode == 0, result.stderr
    printed = [Path(line) for line in result.stdout.splitlines()]
    assert printed and all(p.parent == tmp_path / "run-plots" and p.is_file() for p in printed)


def test_rtctl_report_writes_an_html_page_beside_the_recording_by_default(runs, tmp_path):
    mcap = tmp_path / "run.mcap"
    mcap.write_bytes(runs["dnbs"].read_bytes())
    result = rtctl("report", str(mcap))
    assert result.returncode == 0, result.stderr
    assert result.stdout.splitlines() == [str(tmp_path / "run-report.html")]


def test_rtctl_report_reads_the_rotated_files_of_one_run_as_one_recording(tmp_path):
    first = tmp_path / "run.mcap"
    result = rtctl("run", "--duration", "2", "--telemetry", str(first), "--set", "telemetry.rotate_seconds=1")
    assert result.returncode == 0, result.stderr
    files = [str(first), str(tmp_path / "run.1.mcap")]
    result = rtctl("report", *files, "--out", str(tmp_path / "page.md"))
    assert result.returncode == 0, result.stderr
    text = (tmp_path / "page.md").read_text()
    assert "duration: 2 s (800 rows of 2.5 ms)" in text and f"files: {', '.join(files)}" in text


@pytest.mark.parametrize("command", ["plot", "report"])
def test_a_missing_recording_is_one_line_and_exit_2(command, tmp_path):
    result = rtctl(command, str(tmp_path / "absent.mcap"))
    assert result.returncode == 2
    assert result.stderr.splitlines() == [f"rtctl: error: cannot read recording {tmp_path / 'absent.mcap'}: "
                                          "No such file or directory"]


def test_a_report_page_that_is_neither_md_nor_html_is_refused(runs, tmp_path):
    result = rtctl("report", str(runs["pid"]), "--out", str(tmp_path / "page.txt"))
    assert result.returncode == 2 and "must end in .md or .html" in result.stderr
    assert len(result.stderr.splitlines()) == 1 and not (tmp_path / "page.txt").exists()


@pytest.mark.parametrize("command", ["plot", "report"])
def test_the_help_examples_work_as_printed(command, tmp_path):
    block = rtctl(command, "--help").stdout.split("\nexamples:\n", 1)[1]
    examples = [shlex.split(line, comments=True) for line in block.splitlines() if line.startswith("  rtctl ")]
    assert any(argv[1] == command for argv in examples)
    for argv in examples:
        result = rtctl(*argv[1:], cwd=tmp_path)
        assert result.returncode == 0, f"{' '.join(argv)}: {result.stderr}"


def without_matplotlib(cwd, *args: str) -> subprocess.CompletedProcess:
    """rtctl's main in a Python where `import matplotlib` fails, as on a daemon's install.  It runs in
    ``cwd``, not the checkout: `python -c` puts the working directory first on sys.path, and the
    checkout's rtctl/ is not the installed package (its drivers/ lives beside it)."""
    code = ("import sys; sys.modules['matplotlib'] = None; from rtctl.cli import main; "
            f"sys.exit(main({list(args)!r}))")
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=cwd)


def test_plot_without_matplotlib_is_one_line_naming_the_extra_and_exit_2(runs, tmp_path):
    result = without_matplotlib(tmp_path, "plot", str(runs["pid"]), "--out", str(tmp_path / "figures"))
    assert result.returncode == 2
    assert result.stderr.splitlines() == ["rtctl: error: rtctl plot needs matplotlib: pip install 'rtctl[plot]'"]
    assert not (tmp_path / "figures").exists()


def test_report_without_matplotlib_writes_the_page_without_figures_and_warns(runs, tmp_path):
    page = tmp_path / "run.md"
    result = without_matplotlib(tmp_path, "report", str(runs["pid"]), "--out", str(page))
    assert result.returncode == 0, result.stderr
    assert result.stderr.startswith("rtctl: warning: the page has no figures: rtctl plot needs matplotlib")
    assert "No figures: rtctl plot needs matplotlib" in page.read_text()
    assert not (tmp_path / "run-figures").exists()
