"""The end-of-run report: a per-joint table beside the paper's Table 1."""
from __future__ import annotations

import math

# Table 1 of the paper (real robot, DNBS, t = 20 s), per joint.
PAPER_TABLE1 = (4.1611e-5, 0.0013)


def _paper(i: int) -> str:
    return f"{PAPER_TABLE1[i]:.4e}" if i < len(PAPER_TABLE1) else "-"


def format_report(summary: dict) -> str:
    """The table printed at the end of ``rtctl run``."""
    head = (f"{summary['controller']} on {summary['robot']} ({summary['driver']} backend), "
            f"{summary['trajectory']} trajectory: {summary['ticks']} ticks of "
            f"{summary['period_s'] * 1e3:g} ms = {summary['ticks'] * summary['period_s']:g} s")
    lines = [head, "",
             f"{'joint':>5}  {'RMS eq.27':>11}  {'RMS^2':>11}  {'Table 1':>11}  {'RMS last 5s':>11}  "
             f"{'max|e|':>10}  {'max|tau|':>9}  {'saturated':>9}",
             f"{'':>5}  {'[rad]':>11}  {'[rad^2]':>11}  {'(paper)':>11}  {'[rad]':>11}  "
             f"{'[rad]':>10}  {'[Nm]':>9}  {'ticks':>9}"]
    for i, j in enumerate(summary["joints"]):
        lines.append(f"{i + 1:>5}  {j['rms']:>11.4e}  {j['ms']:>11.4e}  {_paper(i):>11}  "
                     f"{j['rms_tail']:>11.4e}  {j['max_abs_err']:>10.3e}  {j['max_abs_tau']:>9.2f}  "
                     f"{j['sat_fraction'] * 100:>8.2f}%")
    lines.append("")
    lines.append("Table 1 is headed 'mean square error' but eq. 27 takes a square root: both are shown.")
    if any(not math.isnan(j["rms_true"]) for j in summary["joints"]):
        true = ", ".join(f"{j['rms_true']:.4e}" for j in summary["joints"])
        lines.append(f"RMS of the true (unquantized) angle error per joint: {true} rad")
    lines.append(f"start-up to first tick {summary['startup_s']:.2f} s; "
                 f"{summary['sim_speed_x']:.1f}x real time" if summary["clock"] == "simulated"
                 else f"start-up to first tick {summary['startup_s']:.2f} s; {summary['overruns']} overruns")
    for w in summary["warnings"]:
        lines.append(f"warning: {w['reason']} joint {w['joint']} at tick {w['tick']}: {w['detail']}")
    for f in summary["faults"]:
        lines.append(f"FAULT: {f['reason']} at tick {f['tick']}: {f['detail']}")
    return "\n".join(lines)
