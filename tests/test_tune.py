"""rtctl tune: a seeded search that is reproducible and writes a profile that loads."""
from __future__ import annotations

import io
from pathlib import Path

import pytest

from rtctl.model.errors import ConfigError
from rtctl.runtime.config import load_run
from rtctl.tools.tune import load_space, search, write_profile

from support import TUNE_SPACE

REPO = Path(__file__).resolve().parents[1]
DEFAULT = REPO / "config" / "default.yaml"

SPACE = TUNE_SPACE


@pytest.fixture
def space(tmp_path):
    path = tmp_path / "space.yaml"
    path.write_text(SPACE)
    return path


def test_the_same_seed_gives_the_same_search_with_one_or_two_workers(space):
    a = search(DEFAULT, space, [], seed=3, jobs=1, progress=io.StringIO())
    b = search(DEFAULT, space, [], seed=3, jobs=2, progress=io.StringIO())
    assert [t["values"] for t in a["tried"]] == [t["values"] for t in b["tried"]]
    assert [t["score"] for t in a["tried"]] == [t["score"] for t in b["tried"]]


def test_the_first_candidate_is_the_base_profile(space):
    result = search(DEFAULT, space, [], seed=0, jobs=1, progress=io.StringIO())
    assert result["tried"][0]["values"] == {"kp.0": 40000.0, "kd.1": 10.0}


def test_the_best_profile_is_written_and_loads_as_a_controller(space, tmp_path):
    progress = io.StringIO()
    result = search(DEFAULT, space, [], seed=1, jobs=1, progress=progress)
    out = tmp_path / "pid_tuned.yaml"
    write_profile(result, out, "rtctl tune test")
    cfg = load_run(DEFAULT, [f"controller={out}"])
    assert cfg.controller.params.kp[0] == result["best"]["values"]["kp.0"]
    assert cfg.controller.params.kd[1] == result["best"]["values"]["kd.1"]
    assert out.read_text().startswith("# Tuned by: rtctl tune test")
    assert progress.getvalue().count("\n") == 5     # one progress line per candidate


def test_a_log_range_must_be_positive(tmp_path):
    path = tmp_path / "space.yaml"
    path.write_text(SPACE.replace("low: 1.0e+4, high: 1.0e+5, log: true", "low: 0.0, high: 1.0e+5, log: true"))
    with pytest.raises(ConfigError, match="parameters.kp.0: need low < high, and 0 < low"):
        load_space(path)


def test_a_space_without_scenarios_is_refused(tmp_path):
    path = tmp_path / "space.yaml"
    path.write_text(SPACE.split("scenarios:")[0] + "parameters:\n  kp.0: {low: 1.0, high: 2.0}\n")
    with pytest.raises(ConfigError, match="scenarios: expected a non-empty mapping"):
        load_space(path)


def test_small_values_reach_the_config_as_numbers(tmp_path):
    from rtctl.tools.tune import overrides_for  # the --set lines a candidate becomes
    overrides = overrides_for(str(REPO / "config/controllers/pid.yaml"), {"kp.0": 1e-05, "kd.1": 3e20, "ki.0": 7.0})
    cfg = load_run(DEFAULT, overrides)
    assert cfg.controller.params.kp[0] == 1e-05 and cfg.controller.params.kd[1] == 3e20
    assert cfg.controller.params.ki[0] == 7.0


def _written(tmp_path, profile: Path, values: dict) -> str:
    result = {"profile": str(profile), "seed": 0, "budget": 1,
              "best": {"values": values, "score": -4.0,
                       "scenarios": {"paper": {"faults": [], "joints": [{"rms": 1e-5}, {"rms": 2e-5}]}}}}
    out = tmp_path / "tuned.yaml"
    write_profile(result, out, "rtctl tune test")
    return out.read_text()


def test_the_written_profile_keeps_the_base_files_comments_and_changes_only_the_tuned_values(tmp_path):
    base = REPO / "config/controllers/dnbs.yaml"
    text = _written(tmp_path, base, {"joints.0.alpha.error_gain": 12.5, "joints.1.u.error_rate": 0.0123})
    header, body = text.split("\n", 3)[:3], text.split("\n", 3)[3]
    assert header[0] == "# Tuned by: rtctl tune test"
    changed = [(a, b) for a, b in zip(base.read_text().splitlines(), body.splitlines()) if a != b]
    assert len(body.splitlines()) == len(base.read_text().splitlines()) and len(changed) == 2
    assert all(a.split(":")[0] == b.split(":")[0] for a, b in changed)          # the same keys, their values new
    assert "12.5" in changed[0][1] and "0.0123" in changed[1][1]
    assert changed[0][0].split("#")[1] == changed[0][1].split("#")[1]            # a line's own comment stays


def test_a_tuned_profile_tuned_again_has_one_header(tmp_path):
    base = tmp_path / "base.yaml"
    base.write_text(_written(tmp_path, REPO / "config/controllers/pid.yaml", {"kp.0": 50000.0}))
    text = _written(tmp_path, base, {"kp.0": 60000.0})
    assert text.count("# Tuned by:") == 1 and "kp: [60000.0, 2500.0]" in text
    assert "# Decentralized PID, model-free" in text


def test_a_tuned_value_the_base_file_shares_through_an_alias_is_written_without_the_comments(tmp_path):
    base = tmp_path / "base.yaml"
    base.write_text("# gains\ntype: pid\nkp: &gains [40000.0, 2500.0]\nki: *gains\nkd: [200.0, 10.0]\n")
    text = _written(tmp_path, base, {"kp.1": 3000.0})
    assert "could not be kept" in text and "# gains" not in text
    cfg = load_run(DEFAULT, [f"controller={tmp_path / 'tuned.yaml'}"])
    assert cfg.controller.params.kp[1] == 3000.0 and cfg.controller.params.ki[1] == 2500.0
