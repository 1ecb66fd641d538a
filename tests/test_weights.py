"""Saved weights: a warm start restores exactly what was learned, and refuses what does not fit."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rtctl.model.errors import ConfigError, RtctlError
from rtctl.model.trajectory import REF_WIDTH
from rtctl.runtime import runner
from rtctl.runtime.config import load_run
from rtctl.runtime.telemetry import TAU_CMD, read_telemetry
from rtctl.runtime.weights import load_weights, save_weights

REPO = Path(__file__).resolve().parents[1]
DEFAULT = REPO / "config" / "default.yaml"


def build(*overrides):
    parts = runner.build(load_run(DEFAULT, ["driver.backend=analytic", "loop.duration=0.25", *overrides]))
    return parts


def test_saved_weights_load_back_exactly(tmp_path):
    parts = build("controller.warm_start=all")
    runner.execute(parts, save_weights=str(tmp_path / "w.npz"))
    learned = parts.controller.state_dict()
    fresh = build("controller.warm_start=all").controller
    load_weights(tmp_path / "w.npz", fresh)
    restored = fresh.state_dict()
    assert restored.keys() == learned.keys()
    for key in learned:
        np.testing.assert_array_equal(restored[key], learned[key])


def test_loading_weights_keeps_dnbs_terms_and_restarts_its_integrators(tmp_path):
    parts = build()
    runner.execute(parts, save_weights=str(tmp_path / "w.npz"))
    learned = parts.controller
    fresh = build().controller
    initial = fresh.state_dict()
    load_weights(tmp_path / "w.npz", fresh)
    for bank in (fresh.alpha, fresh.u):
        for i in range(2):
            n = bank.L[i]
            constant = bank.E[i, :n].sum(axis=1) == 0
            source = learned.alpha if bank is fresh.alpha else learned.u
            np.testing.assert_array_equal(bank.W[i, :n][constant], bank.W0[i, :n][constant])
            np.testing.assert_array_equal(bank.W[i, :n][~constant], source.W[i, :n][~constant])
    assert not np.array_equal(fresh.state_dict()["joint0.w2"], initial["joint0.w2"])


def test_a_warm_start_computes_tick_0_from_the_saved_weights(tmp_path):
    runner.execute(build(), save_weights=str(tmp_path / "w.npz"))
    torques = {}
    for label, weights in (("cold", None), ("warm", str(tmp_path / "w.npz"))):
        parts = build(f"telemetry.path={tmp_path / label}.csv")
        summary = runner.execute(parts, load_weights=weights)
        assert summary["warm_start"] is (weights is not None)
        _, rows = read_telemetry(tmp_path / f"{label}.csv")
        torques[label] = rows[0, 1 + TAU_CMD]          # joint 1's command at tick 0
    parts = build()
    learned = parts.controller
    learned.warmup()
    load_weights(tmp_path / "w.npz", learned)
    tau, ref = np.zeros(2), np.zeros((2, REF_WIDTH))
    parts.trajectory.evaluate(0, ref)
    learned.step(np.zeros(2), np.zeros(2), ref, tau)     # tick 0: the arm at rest at 0
    assert torques["warm"] == tau[0]
    assert torques["warm"] != torques["cold"]


def test_weights_of_another_controller_type_are_refused(tmp_path):
    runner.execute(build(), save_weights=str(tmp_path / "w.npz"))
    pid = build(f"controller={REPO}/config/controllers/pid.yaml").controller
    with pytest.raises(ConfigError, match="weights of a dnbs controller for 2 joints"):
        load_weights(tmp_path / "w.npz", pid)


def test_a_missing_weights_file_is_named(tmp_path):
    with pytest.raises(ConfigError, match="w.npz: weights file not found"):
        load_weights(tmp_path / "w.npz", build().controller)


def test_a_file_that_is_not_weights_is_refused(tmp_path):
    (tmp_path / "w.npz").write_text("not an archive")
    with pytest.raises(ConfigError, match="not a weights file"):
        load_weights(tmp_path / "w.npz", build().controller)


def test_non_finite_weights_are_not_saved(tmp_path):
    ctl = build().controller
    ctl.u.W[0, 0] = np.nan
    with pytest.raises(RtctlError, match="not finite"):
        save_weights(tmp_path / "w.npz", ctl)
    assert not (tmp_path / "w.npz").exists()
