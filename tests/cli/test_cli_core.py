"""The CLI dispatcher and `cellsim record`: help, one-line errors, a real GIF."""

import re
import subprocess
import sys
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

from cellsim.cli import main


def test_help_lists_commands(capsys):
    with pytest.raises(SystemExit) as info:
        main(["--help"])
    assert info.value.code == 0
    assert "record" in capsys.readouterr().out


def test_record_writes_a_gif_of_the_episode(tmp_path, capsys):
    out = tmp_path / "episode.gif"
    assert main(["record", "--out", str(out), "--seed", "3", "--max-steps", "12"]) == 0
    frames = iio.imread(out, index=None)
    assert frames.shape[0] == 13 and frames.shape[1:3] == (400, 400)
    assert "after 12 steps" in capsys.readouterr().out


def test_the_gif_ends_on_the_outcome_and_return(tmp_path, capsys):
    from PIL import Image

    out = tmp_path / "expert.gif"
    assert main(["record", "--policy", "expert", "--seed", "0", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert printed.startswith("success after ") and ", return " in printed
    frames = iio.imread(out, index=None)
    last, before = frames[-1], frames[-2]
    band = last[-22:]
    assert (band != before[-22:]).any()  # a caption band on the last frame only
    assert band.max() > 200 and np.median(band) < 40  # white text on a dark band
    with Image.open(out) as gif:
        gif.seek(gif.n_frames - 1)
        assert gif.info["duration"] >= 900  # held for about a second


def test_bad_input_is_one_line_without_traceback(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "cellsim.cli", "record", "--out", str(tmp_path / "x.png")],
        capture_output=True, text=True,
    )  # fmt: skip
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0
    assert "expected a .gif or .mp4" in proc.stderr and "Traceback" not in proc.stderr


def _help(capsys, argv):
    with pytest.raises(SystemExit) as info:
        main([*argv, "--help"])
    assert info.value.code == 0
    return " ".join(capsys.readouterr().out.split())  # argparse's line breaks undone


HELP_PAGES = [
    ["evaluate"], ["demos"], ["play"], ["train"], ["plot"], ["sweep"], ["sweep", "plot"],
    ["record"], ["calibrate"], ["calibrate", "synth"], ["calibrate", "detect"],
    ["calibrate", "train-segmenter"], ["calibrate", "simulate-log"], ["calibrate", "fit"],
]  # fmt: skip


@pytest.mark.parametrize("argv", HELP_PAGES, ids=" ".join)
def test_help_pages_cite_no_missing_file_and_no_none_default(capsys, argv):
    text = _help(capsys, argv)
    assert "(default: None)" not in text
    root = Path(__file__).resolve().parents[2]
    # a document the help points to (README.md, docs/NAME.md), not an output such as DIR/x.md
    for cited in re.findall(r"(?<![\w/])(?:docs/[\w-]+|[A-Z][A-Z_]+)\.md\b", text):
        assert (root / cited).is_file(), f"{' '.join(argv)} --help cites {cited}"


def test_every_policy_is_offered_where_a_policy_is_chosen(capsys):
    from agents.policies import POLICY_NAMES

    for command in ("evaluate", "demos", "record", "sweep"):
        text = _help(capsys, [command])
        assert all(name in text for name in POLICY_NAMES), command
        assert "PATH.pt" in text and "run directory" in text, command


def test_play_help_states_the_scale_default(capsys):
    assert "window scale of the 400 px view (default: 2)" in _help(capsys, ["play"])
