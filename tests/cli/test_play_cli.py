"""`cellsim play`: help, one-line errors, no display (the window is tested in tests/agents)."""

import os
import subprocess
import sys

import pytest

from cellsim.cli import main

DISPLAY_VARIABLES = ("DISPLAY", "WAYLAND_DISPLAY", "SDL_VIDEODRIVER")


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


@pytest.mark.parametrize(
    ("environ", "platform", "fragment"),
    [
        ({}, "linux", "neither DISPLAY nor WAYLAND_DISPLAY"),
        ({"DISPLAY": ":0", "SDL_VIDEODRIVER": "offscreen"}, "linux", "offscreen draws no window"),
        ({"SDL_VIDEODRIVER": "dummy"}, "darwin", "dummy draws no window"),
        ({"DISPLAY": ":0"}, "linux", None),
        ({"WAYLAND_DISPLAY": "wayland-0"}, "linux", None),
        ({"SDL_VIDEODRIVER": "kmsdrm"}, "linux", None),  # a console driver needs no DISPLAY
        ({}, "darwin", None),
        ({}, "win32", None),
    ],
)
def test_display_problem(environ, platform, fragment):
    from cellsim.commands.play import display_problem

    reason = display_problem(environ, platform)
    assert reason is None if fragment is None else fragment in reason


def test_play_without_a_display_is_one_line(capsys, monkeypatch, tmp_path):
    pytest.importorskip("pygame")
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")  # tests/conftest.py's headless SDL
    out = tmp_path / "human.npz"
    assert main(["play", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "cellsim play: error: no display: SDL_VIDEODRIVER=dummy" in err
    assert err.count("\n") == 1
    assert not out.exists()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="DISPLAY is the X11 contract")
def test_play_without_display_variables_exits_instead_of_hanging(tmp_path):
    pytest.importorskip("pygame")
    env = {k: v for k, v in os.environ.items() if k not in DISPLAY_VARIABLES}
    proc = subprocess.run(
        [sys.executable, "-m", "cellsim.cli", "play", "--out", str(tmp_path / "h.npz")],
        env=env, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 2
    assert "no display: neither DISPLAY nor WAYLAND_DISPLAY is set" in proc.stderr
