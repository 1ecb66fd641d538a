"""``rtctl plot``: PNG figures of a recording, in the style of the paper's figures 3-6.

One figure per quantity, one subplot per joint (the paper's figures 5 and 6
do so; its 3 and 4, one figure per joint, are the subplots of
``position.png`` here):

- ``position.png``  the reference (solid) and the measured angle (dashed), figs. 3-4
- ``error.png``     the tracking error, reference minus measured angle, fig. 5
- ``torque.png``    the applied torque, the commanded one, the drive's reading (CAN drives), the
                    limits (dashed) when the recording knows them, fig. 6
- ``timing.png``    histograms of the wake-up latency and the compute time, log-scale counts
- ``dnbs.png``      what DNBS learned over time (alpha beside the velocity, the u network's bias and
                    friction nodes, the weight norms): only for a recording with ``dnbs*`` columns
- ``state.png``     the lifecycle state as a step line: only when not every row is ``run`` or a fault
                    latched

Where the recording leaves ``run`` (approach, a stop, a fault), the time
figures shade those spans and mark each fault's onset in red.

matplotlib is an optional extra (``pip install 'rtctl[plot]'``): imported
inside the functions, through its object interface and the Agg canvas, so
that the daemon never loads it and plotting touches no global pyplot state.

A long recording is drawn through :func:`envelope`: at most ``MAX_POINTS``
points per line, each bucket of samples kept as its minimum and maximum, so
a spike of one tick in a 24 h recording still shows, and the time and
memory of a figure are bounded by the points drawn, not the rows recorded.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from rtctl.model.errors import ConfigError, RtctlError
from rtctl.runtime.states import RUN, STATE_NAMES
from rtctl.runtime.watchdogs import REASONS

MAX_POINTS = 20_000      # per line: ~20k points draw in well under a second and show every spike
MAX_SPANS = 200          # non-run spans shaded; more (a flickering state) are left to state.png
MAX_FAULT_MARKS = 20     # fault onsets marked and named in a figure
MISSING_MATPLOTLIB = "rtctl plot needs matplotlib: pip install 'rtctl[plot]'"
# each figure's file name (without .png) and title, in the order they are written
TITLES = {"position": "Trajectory tracking (paper figs. 3-4)", "error": "Tracking error (paper fig. 5)",
          "torque": "Torques (paper fig. 6)", "timing": "Tick timing", "dnbs": "DNBS: what the networks learned",
          "state": "Lifecycle state"}

# dnbs{i}_<name> columns drawn in one row of dnbs.png, and that row's axis
_DNBS_ROWS = ((("alpha",), "velocity [rad/s]"), (("u_bias", "friction"), "u network's terms [Nm]"),
              (("w1_norm", "w2_norm"), "weight norm"))


def plot_recording(rec, out_dir) -> list[Path]:
    """Write the figures of recording ``rec`` (:mod:`rtctl.runtime.recording`) into ``out_dir``
    (created); return the files written, in the order of the module docstring."""
    figure_class = _figure_class()
    if rec.rows.shape[0] == 0:
        raise RtctlError(f"recording {rec.paths[0]}: no rows to plot")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    view = _View(rec)
    makers = {"position": _position, "error": _error, "torque": _torque, "timing": _timing, "dnbs": _dnbs,
              "state": _state}
    return save_figures(out, TITLES, lambda name: makers[name](view, figure_class))


def save_figures(out: Path, names, draw) -> list[Path]:
    """``draw(name)`` for each of ``names``, saved as ``out/NAME.png``; a figure with nothing to draw (None) is
    left out.  The files written, in ``names``' order (rtctl plot's and rtctl soak's report's)."""
    written = []
    for name in names:
        fig = draw(name)
        if fig is not None:
            written.append(out / f"{name}.png")
            fig.savefig(written[-1], dpi=100)
    return written


def available() -> bool:
    """Whether matplotlib can be imported (rtctl report writes its page without figures otherwise)."""
    try:
        _figure_class()
    except ConfigError:
        return False
    return True


def _figure_class():
    """matplotlib's Figure, whose savefig draws on the Agg canvas; ConfigError without matplotlib."""
    try:
        from matplotlib.figure import Figure
    except ImportError:
        raise ConfigError(MISSING_MATPLOTLIB) from None
    return Figure


def envelope(t: np.ndarray, y: np.ndarray, max_points: int = MAX_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """At most about ``max_points`` samples of (t, y) that draw as the same line: each bucket of
    consecutive samples keeps its minimum and maximum, in time order (NaN only where a whole
    bucket is NaN: a gap stays a gap).  Short series are returned as they are."""
    n = y.shape[0]
    if n <= max_points:
        return t, y
    per = math.ceil(n / (max_points // 2))
    whole = n // per * per
    blocks = y[:whole].reshape(-1, per)
    nan = np.isnan(blocks)
    lo = np.argmin(np.where(nan, np.inf, blocks), axis=1)
    hi = np.argmax(np.where(nan, -np.inf, blocks), axis=1)
    base = np.arange(blocks.shape[0]) * per
    index = np.column_stack((base + np.minimum(lo, hi), base + np.maximum(lo, hi))).ravel()
    index = np.concatenate((index, np.arange(whole, n)))
    return t[index], y[index]


class _View:
    """What the figures read of a recording: its time, the joint columns, the non-run spans and the
    fault onsets, computed once."""

    def __init__(self, rec):
        self.rec = rec
        self.columns = set(rec.columns)
        self.n = rec.n_joints
        self.t = rec.column("t")
        self.state = rec.column("state") if "state" in self.columns else None
        self.spans = _spans(self.t, self.state)
        self.faults = fault_onsets(rec)
        self.limits = list((rec.run or {}).get("torque_limit") or [])

    def has(self, name: str) -> bool:
        return name in self.columns

    def column(self, name: str) -> np.ndarray:
        return self.rec.column(name)

    def line(self, ax, name: str, **style) -> bool:
        """Draw column ``name`` against time (enveloped); False, nothing drawn, for a missing or
        all-NaN column (q_true on hardware)."""
        if not self.has(name):
            return False
        y = self.column(name)
        if not np.isfinite(y).any():
            return False
        ax.plot(*envelope(self.t, y), **style)
        return True

    def marks(self, ax) -> None:
        """Shade the spans not in run, mark the fault onsets."""
        for k, (start, end) in enumerate(self.spans):
            ax.axvspan(start, end, color="0.85", zorder=0, lw=0, label=None if k else "not in state run")
        for k, f in enumerate(self.faults[:MAX_FAULT_MARKS]):
            ax.axvline(f["t"], color="tab:red", lw=1.0, zorder=3, label=None if k else "fault")


def _spans(t: np.ndarray, state: np.ndarray | None) -> list[tuple[float, float]]:
    """(start, end) times of the runs of rows not in state run; none when there are more than
    MAX_SPANS (state.png shows those)."""
    if state is None or t.size == 0:
        return []
    off = state != RUN
    if not off.any():
        return []
    edges = np.flatnonzero(np.diff(off.astype(np.int8))) + 1
    bounds = np.concatenate(([0], edges, [off.size]))
    step = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    spans = [(float(t[a]), float(t[b - 1]) + step) for a, b in zip(bounds[:-1], bounds[1:]) if off[a]]
    return spans if len(spans) <= MAX_SPANS else []


def fault_onsets(rec) -> list[dict]:
    """The rows where the fault column turns to a (new) fault: {reason, tick, t}, from the column
    itself, so a recording without its summary has them too."""
    if "fault" not in rec.columns:
        return []
    code = rec.column("fault")
    t = rec.column("t")
    code = np.where(np.isfinite(code), code, 0.0).astype(np.int64)
    prev = np.concatenate(([0], code[:-1]))
    onsets = []
    for row in np.flatnonzero((code != 0) & (code != prev))[:1000]:
        c = int(code[row])
        reason = REASONS[c - 1] if 1 <= c <= len(REASONS) else f"fault code {c}"
        onsets.append({"reason": reason, "row": int(row), "t": float(t[row])})
    return onsets


def _joint_grid(view: _View, figure_class, name: str):
    """A figure of one subplot per joint, stacked, sharing the time axis."""
    fig = figure_class(figsize=(10, 2.6 * view.n + 0.8), layout="constrained")
    axes = fig.subplots(view.n, 1, sharex=True, squeeze=False)[:, 0]
    fig.suptitle(TITLES[name])
    axes[-1].set_xlabel("time [s]")
    for ax in axes:
        view.marks(ax)
        ax.grid(True, lw=0.4, alpha=0.6)
    if view.t.size:
        axes[-1].set_xlim(float(view.t[0]), float(view.t[-1]))
    return fig, axes


def _legend(fig, axes) -> None:
    """One legend for the figure, below the subplots: every joint's lines are styled alike (the
    subplot with the most lines lends its handles)."""
    handles, labels = max((ax.get_legend_handles_labels() for ax in axes), key=lambda hl: len(hl[0]))
    if handles:
        fig.legend(handles, labels, loc="outside lower center", ncols=len(handles), fontsize="small",
                   frameon=False)


def _position(view: _View, figure_class):
    fig, axes = _joint_grid(view, figure_class, "position")
    for i, ax in enumerate(axes, start=1):
        view.line(ax, f"q{i}_ref", color="tab:blue", lw=1.2, label="reference q*_ref")
        view.line(ax, f"q{i}_meas", color="tab:orange", lw=1.2, ls="--", label="measured q*_meas")
        ax.set_ylabel(f"joint {i} position [rad]")
    _legend(fig, axes)
    return fig


def _error(view: _View, figure_class):
    fig, axes = _joint_grid(view, figure_class, "error")
    for i, ax in enumerate(axes, start=1):
        if view.has(f"q{i}_ref") and view.has(f"q{i}_meas"):
            e = view.column(f"q{i}_ref") - view.column(f"q{i}_meas")
            ax.plot(*envelope(view.t, e), color="tab:blue", lw=0.8, label="e = q*_ref - q*_meas")
        ax.set_ylabel(f"joint {i} error [rad]")
        ax.ticklabel_format(axis="y", style="sci", scilimits=(-2, 3))
    _legend(fig, axes)
    return fig


def _torque(view: _View, figure_class):
    """The commanded torque drawn under the applied one: they differ only where the limits cut it."""
    fig, axes = _joint_grid(view, figure_class, "torque")
    for i, ax in enumerate(axes, start=1):
        view.line(ax, f"tau{i}_cmd", color="tab:orange", lw=2.0, alpha=0.7, label="commanded tau*_cmd")
        view.line(ax, f"tau{i}", color="tab:blue", lw=0.8, label="applied tau*")
        view.line(ax, f"tau{i}_drive", color="tab:green", lw=0.8, label="drive's reading tau*_drive")
        limit = view.limits[i - 1] if i <= len(view.limits) else None
        if limit is not None and math.isfinite(limit):
            for sign in (1, -1):
                ax.axhline(sign * limit, color="tab:red", lw=1.0, ls="--", label="torque limit" if sign > 0 else None)
            ax.annotate(f"+-{limit:g} Nm", (1.0, 1.0), xycoords="axes fraction", ha="right", va="bottom",
                        color="tab:red", fontsize="small")
        ax.set_ylabel(f"joint {i} torque [Nm]")
    _legend(fig, axes)
    return fig


def _timing(view: _View, figure_class):
    """A histogram per timing column whose values vary; a constant one (the simulated clock's
    wake_us: 0) is one line in the title; no figure when none varies."""
    varied, constant = [], []
    for name in ("wake_us", "compute_us"):
        if view.has(name):
            x = view.column(name)
            x = x[np.isfinite(x)]
            (varied if x.size and float(x.max()) > float(x.min()) else constant).append((name, x))
    if not varied:
        return None
    fig = figure_class(figsize=(10, 3.2 * len(varied) + 0.6), layout="constrained")
    axes = fig.subplots(len(varied), 1, squeeze=False)[:, 0]
    notes = [f"{name} {x[0]:g} us at every tick" if x.size else f"{name}: no values" for name, x in constant]
    fig.suptitle(TITLES["timing"] + (f" ({'; '.join(notes)})" if notes else ""))
    for ax, (name, x) in zip(axes, varied):
        _histogram(ax, name, x)
    return fig


_TIMING_AXES = {"wake_us": "wake-up latency, past the tick's deadline [us]",
                "compute_us": "compute time of a tick [us]"}


def _histogram(ax, name: str, x: np.ndarray) -> None:
    """Counts on a log scale (the rare slow ticks are the point); log-spaced bins on a log axis when
    the values are positive and span more than a decade and a bit, as compute times do."""
    low, high = float(x.min()), float(x.max())
    if low > 0 and high / low > 20:
        bins = np.geomspace(low, high, 200)
        ax.set_xscale("log")
    else:
        bins = 200
    p50, p99 = np.percentile(x, [50, 99])
    ax.hist(x, bins=bins, color="tab:blue", log=True, label=f"{name}, {x.size} ticks")
    for value, label, style in ((p50, "p50", "-"), (p99, "p99", "--"), (high, "max", ":")):
        ax.axvline(value, color="tab:red", ls=style, lw=1.0, label=f"{label} {value:.1f} us")
    ax.set_xlabel(_TIMING_AXES[name])
    ax.set_ylabel("ticks")
    ax.grid(True, lw=0.4, alpha=0.6)
    ax.legend(loc="upper right", fontsize="small")


def _dnbs(view: _View, figure_class):
    """alpha beside the measured velocity; u's bias and friction nodes; the weight norms."""
    rows = [(wanted, ylabel) for wanted, ylabel in _DNBS_ROWS
            if any(view.has(f"dnbs{i}_{w}") for i in range(1, view.n + 1) for w in wanted)]
    if not rows:
        return None
    fig = figure_class(figsize=(5.5 * view.n, 2.6 * len(rows) + 0.8), layout="constrained")
    axes = fig.subplots(len(rows), view.n, sharex=True, squeeze=False)
    fig.suptitle(TITLES["dnbs"])
    for r, (wanted, ylabel) in enumerate(rows):
        for i in range(1, view.n + 1):
            ax = axes[r, i - 1]
            view.marks(ax)
            ax.grid(True, lw=0.4, alpha=0.6)
            for w in wanted:
                wide = {"lw": 2.2, "alpha": 0.6} if w == "alpha" else {"lw": 1.1}
                view.line(ax, f"dnbs{i}_{w}", label=_DNBS_LABELS[w], **wide)
            if wanted == ("alpha",):        # on top of alpha, thin: where they part, the velocity loop lags
                view.line(ax, f"dq{i}_meas", color="black", lw=0.5, label=f"measured dq{i}_meas")
            ax.set_title(f"joint {i}", fontsize="medium")
            ax.set_ylabel(ylabel)
            if ax.get_legend_handles_labels()[0]:
                ax.legend(loc="best", fontsize="small")
            if r == len(rows) - 1:
                ax.set_xlabel("time [s]")
    return fig


_DNBS_LABELS = {"alpha": "alpha (the velocity asked for)", "u_bias": "u bias (constant node)",
                "friction": "friction node", "w1_norm": "|w1| (alpha network)", "w2_norm": "|w2| (u network)"}


def _state(view: _View, figure_class):
    """The lifecycle state as a step line, faults named; only for a recording not all in run."""
    if view.state is None or (not view.faults and bool(np.all(view.state == RUN))):
        return None
    t, state = view.t, np.where(np.isfinite(view.state), view.state, -1)
    end = float(t[-1]) + (float(np.median(np.diff(t))) if t.size > 1 else 0.0)   # the last row's tick ends
    change = np.flatnonzero(np.diff(state)) + 1
    ts, ys = t[np.concatenate(([0], change))], state[np.concatenate(([0], change))]
    if ts.size > MAX_POINTS:
        ts, ys = envelope(t, state)
    ts, ys = np.append(ts, end), np.append(ys, state[-1])
    fig = figure_class(figsize=(10, 3.2), layout="constrained")
    ax = fig.subplots()
    fig.suptitle(TITLES["state"])
    ax.step(ts, ys, where="post", color="tab:blue", lw=1.2)
    ax.set_yticks(range(len(STATE_NAMES)), STATE_NAMES)
    ax.set_ylim(-0.5, len(STATE_NAMES) - 0.5)
    ax.set_xlabel("time [s]")
    ax.grid(True, lw=0.4, alpha=0.6)
    ax.set_xlim(float(t[0]), end)
    for f in view.faults[:MAX_FAULT_MARKS]:
        ax.axvline(f["t"], color="tab:red", lw=1.0)
        ax.annotate(f"{f['reason']} at {f['t']:.3f} s", (f["t"], len(STATE_NAMES) - 0.7), color="tab:red",
                    fontsize="small", rotation=90, ha="right", va="top")
    return fig
