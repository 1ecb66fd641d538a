"""Reference trajectories, evaluated once per tick into a preallocated array.

A reference row per joint holds, for tick k (t = kT):
  REF_Q      q_d(k)       rad
  REF_DQ     dq_d(k)      rad/s
  REF_DDQ    ddq_d(k)     rad/s^2
  REF_AHEAD  q_d(k + 2)   rad  (the backstepping's r = 2 step look-ahead, eq. 25)
"""
from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numba import njit

from rtctl.model.errors import ConfigError, TrajectoryError
from rtctl.model.robot import MAX_ANGLE
from rtctl.model.schema import param

REF_Q, REF_DQ, REF_DDQ, REF_AHEAD = 0, 1, 2, 3
REF_WIDTH = 4
LOOKAHEAD_TICKS = 2


class Trajectory(ABC):
    """A reference for every joint as a function of the tick number.

    Built once from its config section (see :data:`TRAJECTORIES`), the
    number of joints and the control period (s); :meth:`evaluate` is then
    called every tick and allocates nothing.
    """

    def __init__(self, cfg, n_joints: int, period: float):
        self.cfg = cfg
        self.n_joints = n_joints
        self.period = period

    @abstractmethod
    def evaluate(self, k: int, out: np.ndarray) -> None:
        """Fill ``out`` (n_joints, REF_WIDTH) with the reference at tick k >= 0."""

    def warmup(self) -> None:
        """Compile the kernels (one evaluation of tick 0) before the first tick."""
        self.evaluate(0, np.zeros((self.n_joints, REF_WIDTH)))

    def _times(self, k: int) -> tuple[float, float]:
        """Time of tick k and of the look-ahead tick k + LOOKAHEAD_TICKS, s."""
        return k * self.period, (k + LOOKAHEAD_TICKS) * self.period


# --- the paper's trajectory (section 5.3) ------------------------------------

@njit(cache=True)
def _paper_joint(b, c, d, w, t):
    """q, dq, ddq of  (b + c sin(w t)) (1 - exp(d t^3))  at t (s).

    Written as h(t) g(t) with h = b + c sin(wt) and the start-up envelope
    g = 1 - exp(d t^3), so that g, g' and g'' all vanish at t = 0.
    """
    e = math.exp(d * t ** 3)
    g = 1.0 - e
    dg = -3.0 * d * t ** 2 * e
    ddg = -(6.0 * d * t + 9.0 * d * d * t ** 4) * e
    s = math.sin(w * t)
    h = b + c * s
    dh = c * w * math.cos(w * t)
    ddh = -c * w * w * s
    return h * g, dh * g + h * dg, ddh * g + 2.0 * dh * dg + h * ddg


@njit(cache=True)
def _paper_fill(b, c, d, w, t, t_ahead, out):
    for i in range(out.shape[0]):
        q, dq, ddq = _paper_joint(b[i], c[i], d[i], w[i], t)
        out[i, REF_Q] = q
        out[i, REF_DQ] = dq
        out[i, REF_DDQ] = ddq
        out[i, REF_AHEAD] = _paper_joint(b[i], c[i], d[i], w[i], t_ahead)[0]


@dataclass(frozen=True)
class PaperJoint:
    """One joint of the paper's reference  (b + c sin(omega t)) (1 - exp(d t^3))."""
    b: float = param(doc="angle the joint oscillates about once started", unit="rad", ge=-MAX_ANGLE, le=MAX_ANGLE)
    c: float = param(doc="amplitude of the sine", unit="rad", ge=-MAX_ANGLE, le=MAX_ANGLE)
    # >= -1e6: a 10 ms start-up, and ddq's d^2 t^4 term stays finite (|d| of 1e154 and more overflows it)
    d: float = param(doc="start-up rate; <= 0, else exp(d t^3) blows up", unit="1/s^3", ge=-1e6, le=0)
    # |omega| <= 1e4: below the Nyquist rate of the shortest period (1e-4 s: 31,416 rad/s)
    omega: float = param(doc="angular frequency of the sine", unit="rad/s", ge=-1e4, le=1e4)


PAPER_JOINTS = (
    PaperJoint(b=math.pi / 4, c=math.pi / 18, d=-2.0, omega=5.0),
    PaperJoint(b=math.pi / 3, c=25 * math.pi / 36, d=-1.8, omega=1.0),
)


@dataclass(frozen=True, kw_only=True)  # kw_only: `type` first, with a default
class PaperTrajectory:
    """The paper's reference (section 5.3): every joint starts at rest at 0."""
    type: str = param("paper", doc="trajectory type")
    joints: tuple[PaperJoint, ...] = param(PAPER_JOINTS, doc="one entry per joint, base outwards; "
                                           "defaults to the paper's two joints", min_len=1)
    per_joint: ClassVar[tuple[str, ...]] = ("joints",)

    def build(self, n_joints: int, period: float) -> Trajectory:
        return PaperReference(self, n_joints, period)


class PaperReference(Trajectory):
    def __init__(self, cfg: PaperTrajectory, n_joints: int, period: float):
        super().__init__(cfg, n_joints, period)
        self._b = np.array([j.b for j in cfg.joints], dtype=float)
        self._c = np.array([j.c for j in cfg.joints], dtype=float)
        self._d = np.array([j.d for j in cfg.joints], dtype=float)
        self._w = np.array([j.omega for j in cfg.joints], dtype=float)

    def evaluate(self, k: int, out: np.ndarray) -> None:
        t, t_ahead = self._times(k)
        _paper_fill(self._b, self._c, self._d, self._w, t, t_ahead, out)


# --- a constant set-point ----------------------------------------------------

@njit(cache=True)
def fill_at_rest(q, out):
    """The reference of standing still at ``q``: a set-point, and the loop's hold (rtctl.runtime.motion)."""
    for i in range(out.shape[0]):
        out[i, REF_Q] = q[i]
        out[i, REF_DQ] = 0.0
        out[i, REF_DDQ] = 0.0
        out[i, REF_AHEAD] = q[i]


@dataclass(frozen=True, kw_only=True)  # kw_only: `type` first, with a default
class SetpointTrajectory:
    """A constant target: q_d = q, dq_d = ddq_d = 0 (a step from wherever the arm is)."""
    type: str = param("setpoint", doc="trajectory type")
    q: tuple[float, ...] = param(doc="target angle per joint, base outwards", unit="rad", min_len=1,
                                 ge=-MAX_ANGLE, le=MAX_ANGLE)
    per_joint: ClassVar[tuple[str, ...]] = ("q",)

    def build(self, n_joints: int, period: float) -> Trajectory:
        return SetpointReference(self, n_joints, period)


class SetpointReference(Trajectory):
    def __init__(self, cfg: SetpointTrajectory, n_joints: int, period: float):
        super().__init__(cfg, n_joints, period)
        self._q = np.array(cfg.q, dtype=float)

    def evaluate(self, k: int, out: np.ndarray) -> None:
        fill_at_rest(self._q, out)


# --- a table of points, interpolated -----------------------------------------
#
# The interpolant is a clamped cubic spline with zero velocity at the first
# and last point: C2 (continuous acceleration, so a computed-torque
# feed-forward sees no torque steps) between the points, and C1 into the
# holds before the first and after the last point, where the reference rests
# (dq = ddq = 0).  Like any C2 interpolant it may overshoot between points.

def _table_error(path: str, line: int | None, message: str) -> TrajectoryError:
    where = f"{path}: line {line}: " if line is not None else f"{path}: "
    return TrajectoryError(f"trajectory table {where}{message}")


def _read_lines(path: str) -> list[str]:
    try:
        with open(path, encoding="utf-8-sig") as f:  # -sig: spreadsheets write a BOM
            return f.read().splitlines()
    except (OSError, UnicodeDecodeError) as e:
        reason = e.strerror if isinstance(e, OSError) and e.strerror else str(e)
        raise _table_error(path, None, f"cannot read: {reason}") from None


def _check_header(path: str, line: str, n_joints: int) -> list[str]:
    expected = ["t"] + [f"q{i}" for i in range(1, n_joints + 1)]
    got = [cell.strip() for cell in line.split(",")]
    if got != expected:
        raise _table_error(path, 1, f"header {','.join(got)!r} ({len(got)} columns), expected "
                                    f"{','.join(expected)!r} ({len(expected)} columns, the robot "
                                    f"has {n_joints} joints)")
    return expected


def _parse_row(path: str, lineno: int, line: str, names: list[str]) -> list[float]:
    cells = line.split(",")
    if len(cells) != len(names):
        raise _table_error(path, lineno, f"{len(cells)} cells, expected {len(names)} ({','.join(names)})")
    row = []
    for col, (cell, name) in enumerate(zip(cells, names), start=1):
        try:
            value = float(cell)
        except ValueError:
            raise _table_error(path, lineno, f"column {col} ({name}): {cell.strip()!r} is not a number") from None
        if not math.isfinite(value):
            raise _table_error(path, lineno, f"column {col} ({name}): {cell.strip()!r} is not finite")
        row.append(value)
    return row


def _check_times(path: str, times: list[float], linenos: list[int]) -> None:
    if times[0] < 0:
        raise _table_error(path, linenos[0], f"t = {times[0]!r} is negative; times start at >= 0")
    for a in range(1, len(times)):
        if times[a] <= times[a - 1]:
            raise _table_error(path, linenos[a], f"t = {times[a]!r} is not after t = {times[a - 1]!r} "
                                                 f"on line {linenos[a - 1]}; times must strictly increase")


def load_table(path: str, n_joints: int) -> tuple[np.ndarray, np.ndarray]:
    """Read a ``t,q1,...,qN`` CSV: times (s), shape (n,), and angles (rad), shape (n, N).

    Raises TrajectoryError naming the file (and the line and column) for a
    missing or unreadable file, a wrong header, a bad cell, fewer than two
    rows or times that are negative or not strictly increasing.
    """
    lines = _read_lines(path)
    if not lines:
        raise _table_error(path, None, "empty file; expected a header t,q1,...")
    names = _check_header(path, lines[0], n_joints)
    rows, linenos = [], []
    for lineno, line in enumerate(lines[1:], start=2):
        if line.strip():  # blank lines (a trailing one, say) carry no point
            rows.append(_parse_row(path, lineno, line, names))
            linenos.append(lineno)
    if len(rows) < 2:
        raise _table_error(path, None, f"{len(rows)} data rows, at least 2 are needed")
    table = np.array(rows, dtype=float)
    _check_times(path, table[:, 0].tolist(), linenos)
    return np.ascontiguousarray(table[:, 0]), np.ascontiguousarray(table[:, 1:])


@njit(cache=True)
def _solve_tridiagonal(sub, diag, sup, rhs):
    """Thomas algorithm for every column of rhs; the spline's system is
    strictly diagonally dominant, so no pivoting is needed."""
    n = diag.shape[0]
    c = np.empty(n)
    x = rhs.copy()
    c[0] = sup[0] / diag[0]
    x[0] /= diag[0]
    for i in range(1, n):
        denom = diag[i] - sub[i] * c[i - 1]
        c[i] = sup[i] / denom
        x[i] = (x[i] - sub[i] * x[i - 1]) / denom
    for i in range(n - 2, -1, -1):
        x[i] -= c[i] * x[i + 1]
    return x


def clamped_moments(t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Second derivatives (rad/s^2) at the knots of the cubic spline through
    (t, y) with zero first derivative at both ends; y has one column per joint."""
    h = np.diff(t)
    slope = np.diff(y, axis=0) / h[:, None]
    n = t.shape[0]
    sub, diag, sup = np.zeros(n), np.empty(n), np.zeros(n)
    diag[0], sup[0] = 2 * h[0], h[0]
    diag[-1], sub[-1] = 2 * h[-1], h[-1]
    diag[1:-1] = 2 * (h[:-1] + h[1:])
    sub[1:-1], sup[1:-1] = h[:-1], h[1:]
    rhs = np.empty_like(y)
    rhs[0] = 6 * slope[0]            # end slope 0: 6 (slope_0 - 0)
    rhs[-1] = -6 * slope[-1]         # end slope 0: 6 (0 - slope_last)
    rhs[1:-1] = 6 * np.diff(slope, axis=0)
    return _solve_tridiagonal(sub, diag, sup, rhs)


@njit(cache=True)
def _interval(tk, t):
    """Index i with tk[i] <= t < tk[i + 1]; -1 before the table, n - 1 from its end on."""
    if t < tk[0]:
        return -1
    return min(np.searchsorted(tk, t, side="right") - 1, tk.shape[0] - 1)


@njit(cache=True)
def _spline(tk, y, m, i, j, t):
    """q, dq, ddq of joint j at t (s) in interval i (see _interval), holding the ends."""
    if i < 0:
        return y[0, j], 0.0, 0.0
    if i >= tk.shape[0] - 1:
        return y[-1, j], 0.0, 0.0
    h = tk[i + 1] - tk[i]
    a = tk[i + 1] - t
    b = t - tk[i]
    ca = y[i, j] / h - m[i, j] * h / 6.0
    cb = y[i + 1, j] / h - m[i + 1, j] * h / 6.0
    q = (m[i, j] * a ** 3 + m[i + 1, j] * b ** 3) / (6.0 * h) + ca * a + cb * b
    dq = (m[i + 1, j] * b * b - m[i, j] * a * a) / (2.0 * h) + cb - ca
    ddq = (m[i, j] * a + m[i + 1, j] * b) / h
    return q, dq, ddq


@njit(cache=True)
def _table_fill(tk, y, m, t, t_ahead, out):
    i = _interval(tk, t)
    i_ahead = _interval(tk, t_ahead)
    for j in range(out.shape[0]):
        q, dq, ddq = _spline(tk, y, m, i, j, t)
        out[j, REF_Q] = q
        out[j, REF_DQ] = dq
        out[j, REF_DDQ] = ddq
        out[j, REF_AHEAD] = _spline(tk, y, m, i_ahead, j, t_ahead)[0]


@dataclass(frozen=True, kw_only=True)  # kw_only: `type` first, with a default
class TableTrajectory:
    """Points read from a CSV file, joined by a clamped cubic spline (C2)."""
    type: str = param("table", doc="trajectory type")
    file: str = param(doc="CSV with header t,q1,...,qN: t in s, strictly increasing from >= 0, "
                          "angles in rad; relative paths are resolved against the YAML file")
    per_joint: ClassVar[tuple[str, ...]] = ()  # the joint count is the CSV header's, checked on load

    def build(self, n_joints: int, period: float) -> Trajectory:
        return TableReference(self, n_joints, period)


class TableReference(Trajectory):
    def __init__(self, cfg: TableTrajectory, n_joints: int, period: float):
        super().__init__(cfg, n_joints, period)
        self._t, self._q = load_table(cfg.file, n_joints)
        self._m: np.ndarray | None = None   # the spline's moments: solved at the first evaluation

    def evaluate(self, k: int, out: np.ndarray) -> None:
        if self._m is None:
            # not at build: the solve is a kernel, and rtctl check builds the trajectory but must
            # compile nothing; the loop's warm-up evaluates tick 0, so no tick pays for it
            self._m = clamped_moments(self._t, self._q)
        t, t_ahead = self._times(k)
        _table_fill(self._t, self._q, self._m, t, t_ahead, out)


# --- registry -------------------------------------------------------------------

TRAJECTORIES = {
    "paper": PaperTrajectory,
    "setpoint": SetpointTrajectory,
    "table": TableTrajectory,
}
"""Config class per ``trajectory.type``.  A new type is a config dataclass
(with ``type``, ``per_joint`` and ``build``), its Trajectory and a line here."""


def warm_up_playable(n_joints: int, period: float) -> None:
    """Compile the kernels of every trajectory type an operator may ``play`` (all but table, whose
    file the daemon does not read), so that building one while the loop runs compiles nothing."""
    PaperTrajectory(joints=(PaperJoint(b=0.0, c=0.0, d=0.0, omega=0.0),) * n_joints).build(n_joints, period).warmup()
    SetpointTrajectory(q=(0.0,) * n_joints).build(n_joints, period).warmup()


def build_trajectory(cfg, n_joints: int, period: float, key: str = "trajectory") -> Trajectory:
    """The Trajectory for config section ``cfg`` on a robot of ``n_joints`` at ``period`` (s).

    Raises ConfigError naming ``key``.field when a per-joint list has the
    wrong length, and TrajectoryError when a table file is unusable.
    """
    for name in cfg.per_joint:
        got = len(getattr(cfg, name))
        if got != n_joints:
            joints = "joint" if n_joints == 1 else "joints"
            raise ConfigError(f"{key}.{name}: {got} entries, the robot has {n_joints} {joints}")
    return cfg.build(n_joints, period)
