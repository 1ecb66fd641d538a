"""Reference trajectories: the paper's formula, a set-point and an interpolated table."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from rtctl.model.errors import ConfigError, TrajectoryError
from rtctl.model.trajectory import (
    LOOKAHEAD_TICKS,
    PAPER_JOINTS,
    REF_AHEAD,
    REF_DDQ,
    REF_DQ,
    REF_Q,
    REF_WIDTH,
    TRAJECTORIES,
    PaperJoint,
    PaperTrajectory,
    SetpointTrajectory,
    TableTrajectory,
    build_trajectory,
)

PERIOD = 0.0025


def run(trajectory, ticks) -> np.ndarray:
    """References for the given ticks, shape (len(ticks), n_joints, REF_WIDTH)."""
    out = np.zeros((len(ticks), trajectory.n_joints, REF_WIDTH))
    for row, k in enumerate(ticks):
        trajectory.evaluate(k, out[row])
    return out


def paper_q(joint: PaperJoint, t: float) -> float:
    envelope = 1 - math.exp(joint.d * t ** 3)
    return joint.b * envelope + joint.c * envelope * math.sin(joint.omega * t)


def write_table(tmp_path: Path, text: str, name: str = "points.csv") -> str:
    path = tmp_path / name
    path.write_text(text)
    return str(path)


def table(tmp_path: Path, text: str, n_joints: int = 2, period: float = PERIOD, name: str = "points.csv"):
    return build_trajectory(TableTrajectory(file=write_table(tmp_path, text, name)), n_joints, period)


def table_error(tmp_path: Path, text: str, name: str = "points.csv") -> str:
    with pytest.raises(TrajectoryError) as info:
        table(tmp_path, text, name=name)
    message = str(info.value)
    assert "\n" not in message
    assert name in message
    return message


POINTS = "t,q1,q2\n0.0,0.0,0.0\n0.5,0.4,-0.3\n1.25,0.8,0.2\n2.0,0.1,0.6\n"


# --- the paper's trajectory ----------------------------------------------------

def test_registry_names_each_config_by_its_type_default():
    for name, cls in TRAJECTORIES.items():
        assert cls.__dataclass_fields__["type"].default == name


def test_paper_defaults_are_the_papers_values():
    j1, j2 = PaperTrajectory().joints
    assert (j1.b, j1.c, j1.d, j1.omega) == (math.pi / 4, math.pi / 18, -2.0, 5.0)
    assert (j2.b, j2.c, j2.d, j2.omega) == (math.pi / 3, 25 * math.pi / 36, -1.8, 1.0)


def test_paper_angle_follows_the_formula():
    ticks = range(0, 8000, 97)
    ref = run(build_trajectory(PaperTrajectory(), 2, PERIOD), ticks)
    for row, k in enumerate(ticks):
        for i, joint in enumerate(PAPER_JOINTS):
            assert ref[row, i, REF_Q] == pytest.approx(paper_q(joint, k * PERIOD), abs=1e-12)


def test_paper_starts_at_rest_at_zero():
    ref = run(build_trajectory(PaperTrajectory(), 2, PERIOD), [0])[0]
    assert np.all(ref[:, [REF_Q, REF_DQ, REF_DDQ]] == 0.0)


def test_paper_velocity_and_acceleration_match_finite_differences():
    h = 1e-4  # a fine period, so central differences of q and dq approximate the derivatives
    ticks = np.arange(1, 40000, 331)
    trajectory = build_trajectory(PaperTrajectory(), 2, h)
    here, before, after = run(trajectory, ticks), run(trajectory, ticks - 1), run(trajectory, ticks + 1)
    dq_fd = (after[..., REF_Q] - before[..., REF_Q]) / (2 * h)
    ddq_fd = (after[..., REF_DQ] - before[..., REF_DQ]) / (2 * h)
    np.testing.assert_allclose(here[..., REF_DQ], dq_fd, atol=1e-6)
    np.testing.assert_allclose(here[..., REF_DDQ], ddq_fd, atol=1e-5)


def test_paper_look_ahead_column_is_the_angle_two_ticks_later():
    trajectory = build_trajectory(PaperTrajectory(), 2, PERIOD)
    ticks = np.arange(0, 3000, 37)
    np.testing.assert_array_equal(run(trajectory, ticks)[..., REF_AHEAD],
                                  run(trajectory, ticks + LOOKAHEAD_TICKS)[..., REF_Q])


def test_paper_start_up_rate_is_declared_at_most_zero():
    assert PaperJoint.__dataclass_fields__["d"].metadata["le"] == 0


def test_paper_with_more_joints_than_the_robot_names_the_key():
    cfg = PaperTrajectory(joints=PAPER_JOINTS + (PAPER_JOINTS[0],))
    with pytest.raises(ConfigError, match=r"^trajectory\.joints: 3 entries, the robot has 2 joints$"):
        build_trajectory(cfg, 2, PERIOD)


# --- set-point -----------------------------------------------------------------

def test_setpoint_holds_the_target_at_rest():
    ref = run(build_trajectory(SetpointTrajectory(q=(0.5, -0.5)), 2, PERIOD), [0, 1, 10000])
    np.testing.assert_array_equal(ref[..., REF_Q], [[0.5, -0.5]] * 3)
    np.testing.assert_array_equal(ref[..., REF_AHEAD], [[0.5, -0.5]] * 3)
    assert np.all(ref[..., [REF_DQ, REF_DDQ]] == 0.0)


def test_setpoint_count_mismatch_names_the_key():
    with pytest.raises(ConfigError, match=r"^trajectory\.q: 1 entries, the robot has 2 joints$"):
        build_trajectory(SetpointTrajectory(q=(0.5,)), 2, PERIOD)


# --- table -----------------------------------------------------------------------

def test_table_passes_through_its_points(tmp_path):
    trajectory = table(tmp_path, POINTS, period=0.25)  # every point falls on a tick
    ref = run(trajectory, [0, 2, 5, 8])
    np.testing.assert_allclose(ref[..., REF_Q], [[0.0, 0.0], [0.4, -0.3], [0.8, 0.2], [0.1, 0.6]],
                               atol=1e-12)


def test_table_velocity_and_acceleration_match_finite_differences(tmp_path):
    h = 1e-4
    trajectory = table(tmp_path, POINTS, period=h)
    ticks = np.arange(1, 20000, 173)
    here, before, after = run(trajectory, ticks), run(trajectory, ticks - 1), run(trajectory, ticks + 1)
    dq_fd = (after[..., REF_Q] - before[..., REF_Q]) / (2 * h)
    ddq_fd = (after[..., REF_DQ] - before[..., REF_DQ]) / (2 * h)
    np.testing.assert_allclose(here[..., REF_DQ], dq_fd, atol=1e-6)
    np.testing.assert_allclose(here[..., REF_DDQ], ddq_fd, atol=1e-4)


def test_table_velocity_and_acceleration_are_continuous_at_inner_points(tmp_path):
    h = 1e-6
    trajectory = table(tmp_path, POINTS, period=h)
    for knot in (500000, 1250000):  # t = 0.5 s and 1.25 s
        before, after = run(trajectory, [knot - 1, knot + 1])
        np.testing.assert_allclose(before[:, REF_DQ], after[:, REF_DQ], atol=1e-4)
        np.testing.assert_allclose(before[:, REF_DDQ], after[:, REF_DDQ], atol=1e-3)


def test_table_holds_the_last_point_at_rest_after_its_end(tmp_path):
    ref = run(table(tmp_path, POINTS, period=0.25), [8, 9, 100])
    np.testing.assert_allclose(ref[..., REF_Q], [[0.1, 0.6]] * 3, atol=1e-12)
    assert np.all(ref[..., [REF_DQ, REF_DDQ]] == 0.0)


def test_table_holds_the_first_point_before_its_start(tmp_path):
    ref = run(table(tmp_path, "t,q1,q2\n1.0,0.3,-0.2\n2.0,0.5,0.5\n", period=0.25), [0, 3])
    np.testing.assert_array_equal(ref[..., REF_Q], [[0.3, -0.2]] * 2)
    assert np.all(ref[..., [REF_DQ, REF_DDQ]] == 0.0)


def test_table_look_ahead_column_is_the_angle_two_ticks_later(tmp_path):
    trajectory = table(tmp_path, POINTS)
    ticks = np.arange(0, 1000, 7)
    np.testing.assert_array_equal(run(trajectory, ticks)[..., REF_AHEAD],
                                  run(trajectory, ticks + LOOKAHEAD_TICKS)[..., REF_Q])


def test_shipped_table_example_loads_for_two_joints():
    csv = Path(__file__).resolve().parents[1] / "config" / "trajectories" / "table_example.csv"
    trajectory = build_trajectory(TableTrajectory(file=str(csv)), 2, PERIOD)
    assert run(trajectory, [0])[0, :, REF_Q] == pytest.approx([0.0, 0.0])


def test_table_missing_file_names_it(tmp_path):
    with pytest.raises(TrajectoryError, match="absent.csv.*No such file"):
        build_trajectory(TableTrajectory(file=str(tmp_path / "absent.csv")), 2, PERIOD)


def test_table_header_with_wrong_names_says_what_is_expected(tmp_path):
    message = table_error(tmp_path, "time,a,b\n0,0,0\n1,1,1\n")
    assert "line 1" in message and "'t,q1,q2'" in message


def test_table_header_for_another_joint_count_says_expected_and_got(tmp_path):
    message = table_error(tmp_path, "t,q1,q2,q3\n0,0,0,0\n1,1,1,1\n")
    assert "4 columns" in message and "expected 't,q1,q2' (3 columns" in message


def test_table_empty_file_is_an_error(tmp_path):
    assert "empty" in table_error(tmp_path, "")


def test_table_non_numeric_cell_names_line_and_column(tmp_path):
    message = table_error(tmp_path, "t,q1,q2\n0,0,0\n1,abc,1\n")
    assert "line 3" in message and "column 2 (q1)" in message and "'abc'" in message


def test_table_non_finite_cell_names_line_and_column(tmp_path):
    message = table_error(tmp_path, "t,q1,q2\n0,0,0\n1,1,nan\n")
    assert "line 3" in message and "column 3 (q2)" in message and "not finite" in message


def test_table_row_with_missing_cells_names_the_line(tmp_path):
    assert "line 2: 2 cells, expected 3" in table_error(tmp_path, "t,q1,q2\n0,0\n1,1,1\n")


def test_table_with_one_row_is_too_short(tmp_path):
    assert "at least 2" in table_error(tmp_path, "t,q1,q2\n0,0,0\n")


def test_table_time_not_increasing_names_the_line(tmp_path):
    message = table_error(tmp_path, "t,q1,q2\n0,0,0\n1,1,1\n1,2,2\n")
    assert "line 4" in message and "strictly increase" in message


def test_table_negative_start_time_is_an_error(tmp_path):
    assert "negative" in table_error(tmp_path, "t,q1,q2\n-1,0,0\n1,1,1\n")
