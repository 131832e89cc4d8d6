import math

import pytest

from cellsim.sweep import cells as cells_module
from cellsim.sweep.cells import run_cell
from cellsim.sweep.runner import run_sweep
from tests.sweep.helpers import expert_sweep


class _RecordingPolicy:
    """Pushes the pipette right (out of sight within ~90 steps) and records each episode."""

    name = "recorder"
    obs_mode = "state"
    stack = 1

    def __init__(self):
        self.params = []

    def reset(self, rng):
        self._new = True

    def act(self, obs, env):
        if self._new:
            self.params.append(env.params)
            self._new = False
        return 4


@pytest.mark.parametrize("nominal_others", [False, True])
def test_swept_fields_are_pinned_in_every_episode(monkeypatch, nominal_others):
    policy = _RecordingPolicy()
    monkeypatch.setattr(cells_module, "load_policy", lambda spec, checkpoint=None: policy)
    task, cells = expert_sweep(
        ("youngs_modulus_pa=7000,15000",), episodes=4, randomize_others=not nominal_others
    )
    for cell in cells:
        policy.params.clear()
        (row,) = run_cell(task, cell)
        assert len(policy.params) == 4
        assert all(
            p.cell.youngs_modulus_pa == cell.values["youngs_modulus_pa"] for p in policy.params
        )
        mu = {p.contact.mu_holding for p in policy.params}
        if nominal_others:
            assert mu == {task.base.contact.mu_holding}
        else:  # still drawn from the preset's range, as in training
            assert len(mu) == 4 and all(0.04 <= m <= 0.065 for m in mu)
        assert row["out_of_sight_rate"] == 1.0 and row["success_rate"] == 0.0
        assert math.isnan(row["mean_total_force_n"])  # no successful episode


def test_expert_row_has_the_evaluate_metrics_and_sound_interval(tmp_path):
    task, cells = expert_sweep(episodes=4)
    result = run_sweep(task, cells, tmp_path / "e.csv")
    for row in result.rows:
        assert row["policy"] == "expert" and row["episodes"] == 4
        assert row["success_ci95_lo"] <= row["success_rate"] <= row["success_ci95_hi"]
        assert 0 < row["mean_steps"] <= 500
        if row["success_rate"] > 0:
            assert row["mean_total_force_n"] > 0 and row["mean_total_indentation_um"] > 0


def test_interrupted_evaluate_sweep_resumes_to_the_same_table(tmp_path):
    task, cells = expert_sweep(episodes=2)
    whole = tmp_path / "whole.csv"
    run_sweep(task, cells, whole)
    part = tmp_path / "part.csv"

    def stop_after_two(cell, rows, seen=[]):  # noqa: B006 - counts calls of this one test
        seen.append(cell.index)
        if len(seen) == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_sweep(task, cells, part, on_cell=stop_after_two)
    assert run_sweep(task, cells, part).cells_skipped == 2
    assert part.read_bytes() == whole.read_bytes()
