"""`cellsim play`: help and one-line errors (the window itself is tested in tests/agents)."""

import pytest

from cellsim.cli import main


def test_play_help_explains_the_keys(capsys):
    with pytest.raises(SystemExit):
        main(["play", "--help"])
    out = capsys.readouterr().out
    assert "arrow keys" in out and "Esc" in out and "cellsim[play]" in out


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["play", "--episodes", "0"], "--episodes 0: must be ≥ 1"),
        (["play", "--rate", "0"], "--rate and --scale must be > 0"),
        (["play", "--seed", "-1"], "--seed -1"),
    ],
)
def test_play_bad_input_is_one_line(capsys, argv, message):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
