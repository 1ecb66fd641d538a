"""What a run's references ask of the controller's own limits, known before it runs (``rtctl check``).

A law whose velocity command is clipped (DNBS's alpha, ``controller.joints[i].alpha.output_limit``)
cannot follow a reference faster than the clip: the joint falls behind and stays behind (the
paper's elbow at omega = 3 rad/s asks 6.5 rad/s of a 5 rad/s clip: RMS 0.24 rad on arm A, with 3 %
of ticks at the torque limit).  So ``rtctl check`` compares each joint's peak reference speed with the controller's
:meth:`rtctl.control.base.Controller.velocity_limits`: the trajectory's over the run (or one period
of it, once a periodic one has started up), and the approaches' and moves' ``motion.max_speed``.

The peak is computed here without the trajectories' kernels (``rtctl check`` compiles nothing,
tests/test_numba_cache.py): the paper's reference in closed form on the loop's ticks, a set-point
at rest, a table by the fastest chord between two of its points (the spline through them is at
least that fast somewhere, so that figure is a lower bound).  A trajectory type not known here is
not checked.
"""
from __future__ import annotations

import math

import numpy as np

from rtctl.model.trajectory import PaperTrajectory, SetpointTrajectory, TableTrajectory, load_table
from rtctl.runtime.motion import motion_limits

SETTLED = 40.0               # |d| t^3 beyond which the paper's start-up envelope is 1 within 5e-18
MAX_SAMPLES = 1_000_000      # of a peak's search: beyond it the grid is coarser than the loop's ticks


def peak_speeds(traj, n_joints: int, period: float, duration: float) -> tuple[np.ndarray, bool] | None:
    """Per joint, the fastest |dq_d| (rad/s) the trajectory config ``traj`` asks over ``duration`` s
    (inf: for ever), and whether that is exact (False: a lower bound); None for a type not known."""
    if isinstance(traj, PaperTrajectory):
        return np.array([_paper_peak(j.b, j.c, j.d, j.omega, period, duration) for j in traj.joints]), True
    if isinstance(traj, SetpointTrajectory):
        return np.zeros(n_joints), True
    if isinstance(traj, TableTrajectory):
        t, q = load_table(traj.file, n_joints)
        played = int(np.count_nonzero(t <= duration))     # the points the run reaches
        if played < 2:
            return np.zeros(n_joints), False
        chords = np.abs(np.diff(q[:played], axis=0)) / np.diff(t[:played])[:, None]
        return chords.max(axis=0), False
    return None


def _paper_peak(b: float, c: float, d: float, omega: float, period: float, duration: float) -> float:
    """max |dq| of (b + c sin(omega t)) (1 - exp(d t^3)) on the ticks of [0, duration]: over the
    start-up and one period of the sine after it, when the run is longer (the rest repeats it)."""
    settle = (SETTLED / -d) ** (1.0 / 3.0) if d < 0 else 0.0
    span = settle + (2.0 * math.pi / abs(omega) if omega else 0.0)
    span = min(span, duration)
    step = max(period, span / MAX_SAMPLES)
    t = np.arange(0.0, span + step, step)
    e = np.exp(d * t ** 3)
    s, co = np.sin(omega * t), np.cos(omega * t)
    dq = c * omega * co * (1.0 - e) + (b + c * s) * (-3.0 * d * t ** 2 * e)
    return float(np.abs(dq).max())


def velocity_warnings(cfg, controller) -> tuple[str, ...]:
    """One line per joint whose reference is faster than the controller's velocity command limit:
    the trajectory's peak, or the approaches' and moves' speed limit."""
    limits = controller.velocity_limits()
    if limits is None:
        return ()
    n, found = cfg.robot.n_joints, []
    peaks = peak_speeds(cfg.trajectory.params, n, cfg.loop.period, cfg.loop.duration)
    over = "" if math.isinf(cfg.loop.duration) else f" over {cfg.loop.duration:g} s"
    for i in range(n):
        if peaks is not None and peaks[0][i] > limits[i]:
            asks = f"{peaks[0][i]:.3g} rad/s" if peaks[1] else f"at least {peaks[0][i]:.3g} rad/s"
            found.append(f"trajectory: joint {i + 1} reaches {asks}{over}, faster than the {cfg.controller.name} "
                         f"controller's velocity command limit {limits[i]:g} rad/s: the joint cannot follow it")
    speeds = motion_limits(cfg.motion, cfg.robot)[0]
    for i in range(n):
        if speeds[i] > limits[i]:
            found.append(f"motion.max_speed: joint {i + 1} approaches and moves at up to {speeds[i]:g} rad/s, "
                         f"faster than the {cfg.controller.name} controller's velocity command limit "
                         f"{limits[i]:g} rad/s: the joint cannot follow them")
    return tuple(found)
