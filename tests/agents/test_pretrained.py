"""The agents shipped with the package: present, small, loadable by name, and as good as claimed."""

from pathlib import Path

import pytest

from agents.evaluate import evaluate
from agents.policies import PRETRAINED, make_policy, pretrained_path
from cellsim.errors import CellsimError

CARD = Path(pretrained_path("state")).parent / "README.md"


def test_every_shipped_agent_has_a_file_and_the_card_describes_it():
    total = sum(pretrained_path(name).stat().st_size for name in PRETRAINED)
    assert total <= 10 * 2**20
    card = CARD.read_text(encoding="utf-8")
    for name in PRETRAINED:
        assert f"pretrained:{name}" in card
    for must in ("cellsim train", "--seed", "commit", "cellsim evaluate"):
        assert must in card


def test_loaded_by_name_and_named_in_reports():
    policy = make_policy("pretrained:state")
    assert policy.name == "pretrained:state" and policy.obs_mode == "state"
    pixels = make_policy("pretrained:pixels", field_guard="observed")
    assert pixels.name == "pretrained:pixels" and pixels.obs_mode == "pixels"
    with pytest.raises(CellsimError, match="ships state, pixels"):
        make_policy("pretrained:colour")


def test_cli_evaluates_the_shipped_agent(capsys):
    from cellsim.cli import main

    argv = ["evaluate", "--policy", "pretrained:state", "--episodes", "2", "--json"]
    assert main([*argv, "--workers", "2"]) == 0
    out = capsys.readouterr().out
    assert '"success_rate"' in out and '"policy": "pretrained:state"' in out


@pytest.mark.slow
def test_the_state_agent_rotates_nearly_every_new_cell():
    # evaluation seed 3: neither the seed its card reports nor the one it was chosen on. On 100
    # episodes an agent at 99.4 % fails twice or more one time in eight: this bar catches a
    # wrong or broken file; the claim itself is checked on 1000 episodes below
    summary = evaluate("pretrained:state", episodes=100, seed=3, workers=2).summary()
    assert summary["success_rate"] >= 0.97
    assert summary["out_of_sight_rate"] == 0.0


@pytest.mark.expensive
def test_the_state_agent_rotates_99_percent_of_1000_new_cells():
    summary = evaluate("pretrained:state", episodes=1000, seed=3, workers=2).summary()
    assert summary["success_rate"] >= 0.99
    assert summary["out_of_sight_rate"] <= 0.001


@pytest.mark.slow
def test_the_pixel_agent_rotates_nearly_every_new_cell_with_its_guard():
    # the same evaluation seed as the state agent's test, not the card's: 97 of these 100
    # episodes on the development machine; the bar leaves one episode for float differences
    # between machines (a flipped greedy choice changes an episode), the claim itself is checked
    # on 1000 episodes below
    summary = _guarded_pixel_agent(episodes=100)
    assert summary["success_rate"] >= 0.96
    assert summary["out_of_sight_rate"] == 0.0


@pytest.mark.expensive
def test_the_pixel_agent_rotates_97_percent_of_1000_new_cells_with_its_guard():
    summary = _guarded_pixel_agent(episodes=1000)
    assert summary["success_rate"] >= 0.97
    assert summary["out_of_sight_rate"] <= 0.001


def _guarded_pixel_agent(episodes: int) -> dict:
    """The pixel agent's summary on evaluation seed 3, acting with its observed field guard."""
    guard = {"field_guard": "observed"}
    report = evaluate("pretrained:pixels", episodes=episodes, seed=3, workers=2,
                      policy_options=guard)  # fmt: skip
    return report.summary()
