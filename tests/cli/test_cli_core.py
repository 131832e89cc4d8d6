"""The CLI dispatcher and `cellsim record`: help, one-line errors, a real GIF."""

import subprocess
import sys

import imageio.v3 as iio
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


def test_bad_input_is_one_line_without_traceback(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "cellsim.cli", "record", "--out", str(tmp_path / "x.png")],
        capture_output=True, text=True,
    )  # fmt: skip
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0
    assert "expected a .gif or .mp4" in proc.stderr and "Traceback" not in proc.stderr
