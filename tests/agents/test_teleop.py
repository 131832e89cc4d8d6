"""Teleoperation: synthetic key events drive the window and the recording, headless."""

import os

import numpy as np
import pytest

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
pygame = pytest.importorskip("pygame")

from agents.demos import load_demos  # noqa: E402
from agents.evaluate import episode_seeds  # noqa: E402
from agents.teleop import REPEAT_DELAY_S, TeleopApp, TeleopSession  # noqa: E402


class FakeClock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def _key(kind, key):
    pygame.event.post(pygame.event.Event(kind, key=key, mod=0, unicode="", scancode=0))


def test_key_presses_record_the_transitions_they_should(tmp_path):
    out = tmp_path / "human.npz"
    session = TeleopSession(out, seed=5, env_kwargs={"max_episode_steps": 6})
    clock = FakeClock()
    app = TeleopApp(session, scale=1.0, clock=clock)
    presses = [pygame.K_LEFT, pygame.K_LEFT, pygame.K_UP, pygame.K_SPACE]
    for k in presses:
        _key(pygame.KEYDOWN, k)
        _key(pygame.KEYUP, k)
    app.run(max_frames=1)  # one frame handles the queued events; run() saves at the end
    data = load_demos(out)
    assert list(data.actions) == [3, 3, 1, 0]
    assert data.policy == "human" and data.n_episodes == 1
    assert int(data.episode_seed[0]) == episode_seeds(5, 1)[0]
    assert not data.terminated.any() and not data.truncated.any()  # saved mid-episode
    tip = session.last_info["pipette_tip_um"]
    x0 = data.states[0][0] * 100.0
    assert tip[0] == pytest.approx(x0 - 2.0, abs=1e-3)
    session.close()


def test_held_key_repeats_and_episodes_end_restart_and_save(tmp_path):
    out = tmp_path / "human.npz"
    session = TeleopSession(out, seed=1, env_kwargs={"max_episode_steps": 5}, repeat_hz=10.0)
    clock = FakeClock()
    session.key_down("right", clock())  # one move now
    clock.t += REPEAT_DELAY_S + 0.25  # held: repeats at 0.3 s, 0.4 s and 0.5 s
    session.tick(clock())
    assert session.steps == 4
    session.key_up("right")
    clock.t += 1.0
    session.tick(clock())
    assert session.steps == 4
    session.key_down("down", clock())  # 5th step: truncated at the limit
    assert session.done and session.last_outcome == "timeout"
    session.key_down("left", clock())  # starts the next episode, does not move
    assert not session.done and session.steps == 0
    session.key_down("left", clock())
    session.key_down("r", clock())  # abandon: the one-step episode is dropped
    session.key_down("up", clock())
    session.key_down("s", clock())
    data = load_demos(out)
    assert list(data.actions) == [4, 4, 4, 4, 2, 1]
    assert list(data.episode_length) == [5, 1]
    assert data.truncated[4] and not data.truncated[5]
    seeds = episode_seeds(1, 3)
    assert list(data.episode_seed) == [seeds[0], seeds[2]]
    assert np.array_equal(data.frames[0], load_demos(out).frames[0])
    session.close()


def test_window_closes_after_the_requested_episodes(tmp_path):
    out = tmp_path / "h.npz"
    session = TeleopSession(out, seed=2, env_kwargs={"max_episode_steps": 2}, max_episodes=1)
    app = TeleopApp(session, scale=0.5, clock=FakeClock())
    for _ in range(2):
        _key(pygame.KEYDOWN, pygame.K_DOWN)
    assert app.run(max_frames=50) == out
    assert not app.running and load_demos(out).n_episodes == 1
    session.close()
