"""Ctrl-C on a running `cellsim sweep` keeps the finished cells; rerunning completes the table."""

import os
import signal
import subprocess
import sys
import time

import pytest

ARGS = [
    "sweep",
    "--param",
    "youngs_modulus_pa=8000:12000:4",
    "--param",
    "holding_pressure_pa=3000,5000",
    "--episodes",
    "15",
    "--seed",
    "4",
    "--quiet",
]


def _cellsim(*args):
    return [sys.executable, "-m", "cellsim.cli", *args]


def _default_sigint():
    signal.signal(signal.SIGINT, signal.SIG_DFL)  # a shell may start children with it ignored


@pytest.mark.slow
@pytest.mark.skipif(sys.platform == "win32", reason="process groups and SIGINT are POSIX")
def test_ctrl_c_keeps_finished_cells_and_rerun_completes(tmp_path):
    out = tmp_path / "part.csv"
    proc = subprocess.Popen(
        _cellsim(*ARGS, "--workers", "2", "--out", str(out)),
        start_new_session=True,
        preexec_fn=_default_sigint,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and proc.poll() is None:
        if out.exists() and len(out.read_text(encoding="utf-8").splitlines()) >= 3:
            break  # header and two cells written
        time.sleep(0.05)
    assert proc.poll() is None, "the sweep finished before it could be interrupted"
    sent = time.monotonic()
    os.killpg(proc.pid, signal.SIGINT)  # what a terminal's Ctrl-C does
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130
    assert time.monotonic() - sent < 10  # the running cells are dropped, not waited for
    assert "rerun the same command to resume" in err
    kept = len(out.read_text(encoding="utf-8").splitlines()) - 1
    assert 2 <= kept < 8

    done = subprocess.run(_cellsim(*ARGS, "--workers", "2", "--out", str(out), "--json"),
                          capture_output=True, text=True, check=True)  # fmt: skip
    assert f'"cells_resumed": {kept}' in done.stdout
    whole = tmp_path / "whole.csv"
    subprocess.run(_cellsim(*ARGS, "--out", str(whole)), check=True)
    assert out.read_bytes() == whole.read_bytes()
