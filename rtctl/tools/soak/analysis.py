"""From what a soak ran (rtctl.tools.soak.run) to its result: each segment's recording read back, the invariants
judged (rtctl.tools.soak.invariants), the report written (rtctl.tools.soak.report).

The invariants, in the report's order:
  setup         the drives and the first daemon started (else the soak stops there, and says why);
  events        every event got its expected reaction within its deadline;
  unexpected    no daemon exit that no event made (a crash, a fault ending a run);
  start_retries starts that failed at set-up (exit 3) and were retried, as the unit retries them: at
                most the campaign's bound;
  segments      each process's recording holds every tick from its start, at most the unflushed tail
                lost at a SIGKILL (two blocks: the one being filled and one in the writer's queue);
  torque_off    no torque applied in a row of state stopped or fault, in any segment;
  drives        the emulated drives took no torque while disabled, and none was left enabled at the end;
  frames        per segment that ended with a summary, each kind of frame the daemon sent (sent_*) as
                often as the emulated drives received it (received_*, their counts between the segment's
                start and its end); the others are listed as not compared, with the reason;
  growth        resident memory, open files and threads of the daemon, slopes per hour within bounds;
  stability     wake-up p99 and tracking RMS of the last windows against the first.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from rtctl.model.errors import RtctlError
from rtctl.runtime.recording import open_recordings
from rtctl.runtime.states import FAULT, STOPPED
from rtctl.tools.soak.invariants import (
    check_events,
    check_frames,
    check_growth,
    check_segments,
    check_stability,
    first_failure,
    frame_counts,
    frame_delta,
    invariant,
)
from rtctl.tools.soak.procstats import Sampler
from rtctl.tools.soak.windows import contiguity, windows

ENABLED_STATES = ("operation enabled", "motor mode")    # a drive's record: torque on (CiA 402, MIT)


def start_sampler(s, every: float) -> Sampler:
    return Sampler(s.daemon.pid, every).start()


def analyse(s, plan, sampler, interrupted: bool, started_utc: str, setup_error: str | None = None) -> dict:
    """The soak's result dict (the shape rtctl.tools.soak.report writes)."""
    segments, wins, torque, frames = [], [], [], []
    for seg in s.segments:
        d, w, t, summary = _segment(s, seg)
        d["frames"] = _frames(seg, summary)
        segments.append(d)
        frames.append(d["frames"])
        wins += w
        torque += t
    samples = sampler.samples if sampler is not None else []
    bounds = dataclasses.asdict(s.c.bounds)
    bounds = {k: v for k, v in bounds.items() if v is not None}
    bounds["warmup_s"] = bounds.pop("warmup")
    allowed_retries = bounds.pop("start_retries")
    invariants = [
        invariant("setup", setup_error is None, setup_error or "the drives and the daemon started"),
        check_events(s.events),
        _unexpected(s.unexpected),
        _start_retries(s.start_retries, allowed_retries),
        check_segments(segments),
        _torque_off(torque),
        _drives(s),
        check_frames(frames if s.c.drives == "emulate" else None),
        check_growth(samples, bounds),
        check_stability(wins, bounds),
    ]
    failure = first_failure(invariants)
    return {"campaign": s.c.name, "started_utc": started_utc, "duration_s": s.c.duration, "wall_s": s.now(),
            "interrupted": interrupted, "planned_events": len(plan), "events": s.events, "segments": segments,
            "unexpected_exits": s.unexpected, "start_retries": s.start_retries, "samples": samples,
            "windows": wins, "invariants": invariants, "ok": failure is None and not interrupted,
            "first_failure": failure}


def _segment(s, seg) -> tuple[dict, list[dict], list[str], dict | None]:
    """The segment's figures, its windows (placed on the soak's time line), its torque-off violations and
    its recording's summary (None: none, as after a SIGKILL)."""
    d = {"index": seg.index, "pid": seg.pid, "started_s": round(seg.started_s, 3),
         "ended_s": None if seg.ended_s is None else round(seg.ended_s, 3), "exit_code": seg.exit_code,
         "killed": seg.killed, "files": seg.files, "rows": 0, "lost_rows": None, "lost_allowed": 0,
         "contiguous": False}
    if seg.setup_failed:            # a start retried: no tick ran, so there is no run to check
        d.update(contiguous=True, lost_rows=0, detail="set-up failed before the first tick (exit 3): retried")
        return d, [], [], None
    if not seg.files:
        d["detail"] = "no recording"
        return d, [], [], None
    try:
        rec = open_recordings(seg.files)
    except RtctlError as exc:
        d["detail"] = str(exc)
        return d, [], [], None
    cont = contiguity(rec, s.period)
    d["rows"], d["contiguous"] = cont["rows"], cont
    if seg.killed:      # what the last status showed run, less what the file holds: the unflushed tail
        d["lost_rows"] = max(0, seg.last_ticks - cont["rows"])
        d["lost_allowed"] = 2 * s.chunk_rows
    else:               # a clean exit flushes every row: the summary's ticks are all there
        ticks = (rec.summary or {}).get("ticks")
        d["lost_rows"] = None if ticks is None else max(0, ticks - cont["rows"])
    w = windows(rec, s.c.window, s.period)
    offset = seg.ready_s or seg.started_s
    for x in w:
        x["segment"] = seg.index
        x["soak_s"] = round(offset + x["start_s"], 3)
    return d, w, _torque_in_off_states(rec, seg.index), rec.summary


def _frames(seg, summary: dict | None) -> dict:
    """The segment's entry for the invariant frames: what the daemon sent and the drives received per kind,
    or why the two cannot be compared."""
    entry: dict = {"segment": seg.index}
    why = _not_comparable(seg, summary)
    if why:
        entry["not_compared"] = why
        if seg.received_at_kill is not None:      # what the killed drives received of it, for the record
            entry["received_until_killed"] = frame_delta(frame_counts(seg.received_at_kill, "received_"),
                                                         frame_counts(seg.received_before or {}, "received_"))
        return entry
    entry["sent"] = frame_counts(summary["driver_counters"], "sent_")
    entry["received"] = frame_delta(frame_counts(seg.received_after, "received_"),
                                    frame_counts(seg.received_before, "received_"))
    entry["settled"] = seg.received_settled
    return entry


def _not_comparable(seg, summary: dict | None) -> str:
    """Why the segment's frames cannot be compared ("" when they can)."""
    if seg.setup_failed:
        return "set-up failed (exit 3): no summary"
    if seg.killed:
        return "SIGKILLed: no summary"
    if seg.drives_replaced:
        return "the drives were replaced during it (kill_drives): two emulators counted its frames"
    if seg.ended_s is None:
        return "its end was not seen"
    if seg.received_before is None or seg.received_after is None:
        return seg.received_unread or "the drives' record was not read"
    if summary is None:
        return f"no summary in its recording (exit {seg.exit_code})"
    if "driver_counters" not in summary:
        return "its summary has no driver_counters"
    return ""


def _torque_in_off_states(rec, segment: int) -> list[str]:
    """Rows of state stopped or fault whose applied torque is not zero."""
    if not rec.rows.size:
        return []
    state = rec.column("state")
    off = (state == STOPPED) | (state == FAULT)
    taus = [c for c in rec.columns if c.startswith("tau") and c[3:].isdigit()]
    bad = np.zeros(off.shape, dtype=bool)
    for c in taus:
        bad |= off & (rec.column(c) != 0.0)
    if not bad.any():
        return []
    k = int(np.flatnonzero(bad)[0])
    return [f"segment {segment}: {int(bad.sum())} rows with torque in state stopped/fault, the first at "
            f"t = {rec.column('t')[k]:.4f} s"]


def _torque_off(problems: list[str]) -> dict:
    if problems:
        return invariant("torque_off", False, problems[0] + (f" ({len(problems) - 1} more)" if len(problems) > 1
                                                              else ""), {"violations": len(problems)})
    return invariant("torque_off", True, "no torque applied in any row of state stopped or fault")


def _unexpected(exits: list[dict]) -> dict:
    if exits:
        e = exits[0]
        return invariant("unexpected", False, f"the daemon exited on its own ({e['exit']}) at {e['at_s']} s"
                                              + (f": {e['detail']}" if e.get("detail") else "")
                                              + (f" ({len(exits) - 1} more)" if len(exits) > 1 else ""),
                         {"exits": exits})
    return invariant("unexpected", True, "no exit that no event made")


def _start_retries(retries: list[dict], allowed: int) -> dict:
    figures = {"retries": retries, "allowed": allowed}
    if len(retries) > allowed:
        r = retries[0]
        return invariant("start_retries", False, f"{len(retries)} starts failed at set-up ({allowed} allowed); the "
                                                 f"first at {r['at_s']} s: {r['detail'] or 'exit 3'}", figures)
    return invariant("start_retries", True, f"{len(retries)} starts failed at set-up and were retried "
                                            f"({allowed} allowed)", figures)


def _drives(s) -> dict:
    """The emulated drives' record at the end: no torque taken while disabled, none left enabled."""
    if s.c.drives != "emulate":
        return invariant("drives", True, "real drives: no record to read", {})
    record = s.final_record
    if record is None:
        return invariant("drives", False, "the emulated drives' record could not be read at the end")
    drives = record.get("drives", [])
    taken = {d["joint"]: d.get("torque_while_disabled", 0) for d in drives}
    on = [d["joint"] for d in drives if d.get("state") in ENABLED_STATES]
    figures = {"torque_while_disabled": taken, "enables": {d["joint"]: d.get("enables") for d in drives},
               "enabled_at_end": on}
    if any(taken.values()):
        j = next(j for j, n in taken.items() if n)
        return invariant("drives", False, f"the drive of joint {j} received {taken[j]} torque commands while "
                                          f"disabled", figures)
    if on:
        return invariant("drives", False, f"drive(s) of joint(s) {on} still enabled after the daemon stopped",
                         figures)
    return invariant("drives", True, f"{len(drives)} drives: no torque while disabled, all disabled at the end",
                     figures)


def report(result: dict, out) -> list:
    from rtctl.tools.soak.report import write_report
    return write_report(result, out)
