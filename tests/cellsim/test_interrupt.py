"""Ctrl-C always stops a run, whichever of pymunk's cffi callbacks it lands in."""

import os
import random
import select
import signal
import subprocess
import sys
import textwrap
import time

import pymunk._callbacks
import pytest

from cellsim.params import SimParams
from cellsim.world import World

P = SimParams()

posix_only = pytest.mark.skipif(sys.platform == "win32", reason="SIGINT delivery is POSIX")


def _pressing_world():
    """A world whose next moves press the pipette's flat edge into the top of the cell."""
    w = World(P, 0.0, (-20.0, P.cell.semi_minor_um + 2.0))
    for _ in range(3):
        w.move(0.0, -1.0)
    assert w.move(0.0, 0.0).in_contact
    return w


@pytest.fixture
def python_sigint():
    """SIGINT as a plain script sees it (restored afterwards)."""
    before = signal.getsignal(signal.SIGINT)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, before)


@posix_only
def test_an_interrupt_inside_the_contact_callback_stops_the_move(monkeypatch, capfd, python_sigint):
    original = World._on_cell_contact

    def interrupted(self, arbiter, space, data):
        signal.raise_signal(signal.SIGINT)  # Ctrl-C at this very moment, outside any try
        sum(range(1000))  # bytecode for the pending signal handler to run in
        return original(self, arbiter, space, data)

    w = _pressing_world()
    monkeypatch.setattr(World, "_on_cell_contact", interrupted)
    w = World.from_state(w.snapshot(), w.holding_rect_um[2])  # registers the patched callback
    moves = w.moves
    with pytest.raises(KeyboardInterrupt):
        w.move(0.0, -1.0)
    assert w.moves == moves + 1  # the move was completed, then interrupted
    assert "Exception ignored" not in capfd.readouterr().err
    monkeypatch.undo()
    w = World.from_state(w.snapshot(), w.holding_rect_um[2])
    assert w.move(0.0, 0.0).in_contact  # the state after the interrupted move is whole


@posix_only
def test_an_interrupt_inside_a_shape_query_callback_stops_the_move(
    monkeypatch, capfd, python_sigint
):
    # Come down through the top of the cell onto the holding pipette's upper face (y = 50 µm).
    w = World(P, 0.0, (-100.0, 64.0))
    for _ in range(14):
        w.move(0.0, -1.0)
    assert w.tip_um == (-100.0, 50.0)
    original = pymunk._callbacks.ShapeQueryInfo

    def interrupted(*args, **kwargs):
        signal.raise_signal(signal.SIGINT)
        sum(range(1000))
        return original(*args, **kwargs)

    monkeypatch.setattr(pymunk._callbacks, "ShapeQueryInfo", interrupted)
    with pytest.raises(KeyboardInterrupt):
        w.move(0.0, -1.0)
    monkeypatch.undo()
    assert "Exception ignored" not in capfd.readouterr().err
    assert w.tip_um == (-100.0, 50.0)  # the query saw the holding pipette: the move was refused


LOOP = textwrap.dedent(
    """
    from cellsim.params import SimParams
    from cellsim.world import World

    P = SimParams()
    w = World(P, 0.0, (-20.0, P.cell.semi_minor_um + 2.0))
    while True:
        try:
            print("ready", flush=True)  # inside the try: the next Ctrl-C comes after this line
            while True:  # press and release the top of the cell: callbacks on every move
                for dy in (-1.0,) * 6 + (1.0,) * 6:
                    w.move(0.0, dy)
        except KeyboardInterrupt:
            pass
    """
)


def _line_within(proc, timeout_s):
    """The child's next stdout line, or None if it says nothing for ``timeout_s``."""
    ready, _, _ = select.select([proc.stdout], [], [], timeout_s)
    return proc.stdout.readline().decode().strip() if ready else None


@pytest.mark.slow
@posix_only
def test_sigint_at_random_moments_always_raises_keyboard_interrupt():
    # Without the deferral about one Ctrl-C in 15 lands in a callback and is dropped.
    rng = random.Random(0)
    proc = subprocess.Popen(
        [sys.executable, "-c", LOOP],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        bufsize=0,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        assert _line_within(proc, 60) == "ready"
        for k in range(150):
            time.sleep(rng.uniform(0.0, 0.01))
            os.kill(proc.pid, signal.SIGINT)
            if _line_within(proc, 5) != "ready":
                pytest.fail(f"Ctrl-C number {k + 1} was swallowed")
    finally:
        proc.kill()
        _, err = proc.communicate()
    assert b"Exception ignored" not in err


@pytest.mark.slow
@posix_only
def test_ctrl_c_stops_cellsim_demos_and_keeps_the_old_file(tmp_path):
    out = tmp_path / "int.npz"
    out.write_bytes(b"an earlier recording")
    args = ["demos", "--policy", "expert", "--episodes", "300", "--quiet", "--out", str(out)]
    proc = subprocess.Popen(
        [sys.executable, "-m", "cellsim.cli", *args],
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    time.sleep(4.0)  # imports done, episodes running
    assert proc.poll() is None, "the recording finished before it could be interrupted"
    os.killpg(proc.pid, signal.SIGINT)  # what a terminal's Ctrl-C does
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, err
    assert "cellsim demos: interrupted" in err
    assert "Exception ignored" not in err
    assert out.read_bytes() == b"an earlier recording"
    assert [p.name for p in tmp_path.iterdir()] == ["int.npz"]  # no temporary file left
