"""Human teleoperation (``cellsim play``): drive the injection pipette with the arrow keys.

A person sees the colour view of the scene (scaled up) with the force F_I, the indentation d,
the polar angle, the step, the episode's return and its outcome, and moves the pipette by one
1 µm action per key press, or at a steady rate while an arrow key is held. Every transition is
recorded in the ``cellsim-demos/1`` format of :mod:`agents.demos` (the same as ``cellsim
demos``), so that a person can record the paper's 200 episodes in a sitting.

Keys
----
=================  =========================================================================
arrow keys         move the pipette 1 µm (held: repeat after 0.3 s at ``repeat_hz``)
space              wait one step (action 0, stay)
Enter / any arrow  after an episode ends: start the next one
R                  abandon the current episode (not saved) and start a new one
S                  save the recording now (the window stays open)
Esc / close        save and quit (an unfinished episode is kept, its last step not "done")
=================  =========================================================================

The logic lives in :class:`TeleopSession`, which knows nothing of pygame (keys are names such
as ``"left"``), and the window in :class:`TeleopApp`, which turns pygame events into session
calls; tests drive both with synthetic key events under ``SDL_VIDEODRIVER=dummy``.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from agents.demos import DemoRecorder, FrameDrawer, save_demos
from agents.evaluate import EpisodeMetrics, episode_seeds

__all__ = ["KEY_ACTIONS", "TeleopApp", "TeleopSession"]

KEY_ACTIONS: Mapping[str, int] = {"space": 0, "up": 1, "down": 2, "left": 3, "right": 4}
"""Key name → env action (0 stay, 1 up, 2 down, 3 left, 4 right)."""

REPEAT_DELAY_S = 0.3
"""Hold an arrow key this long before it repeats [s]."""

STATUS_HEIGHT_PX = 96
"""Height of the text panel under the scene [px]."""


class TeleopSession:
    """Episodes driven by key presses, recorded for a demonstrations file.

    Parameters
    ----------
    out : path-like
        Where :meth:`save` writes the recording (``cellsim-demos/1``).
    seed : int, default 0
        Episode i uses ``episode_seeds(seed, i + 1)[i]``, as ``cellsim demos`` does.
    env_kwargs : mapping, optional
        Arguments of :class:`cellsim.env.CellRotationEnv` (not ``obs_mode``/``render_mode``).
    repeat_hz : float, default 15
        Actions per second while an arrow key is held.
    max_episodes : int, optional
        Stop after this many finished episodes (the window then saves and closes).
    """

    def __init__(
        self,
        out: str | os.PathLike[str],
        seed: int = 0,
        env_kwargs: Mapping[str, Any] | None = None,
        repeat_hz: float = 15.0,
        max_episodes: int | None = None,
    ) -> None:
        import cellsim

        if not repeat_hz > 0:
            raise ValueError(f"repeat_hz = {repeat_hz!r} must be > 0")
        if max_episodes is not None and max_episodes < 1:
            raise ValueError(f"max_episodes = {max_episodes!r} must be ≥ 1")
        self.out = Path(out)
        self.seed = int(seed)
        self.repeat_hz = float(repeat_hz)
        self.max_episodes = max_episodes
        self.env = cellsim.make_env(
            stack=1,
            obs_mode="state",
            render_mode="rgb_array",
            **{**dict(env_kwargs or {}), "stroke_memory": True},  # kept in the demos
        )
        self.recorder = DemoRecorder("human", stack=1)
        self._draw = FrameDrawer()
        self.episode_index = 0
        self.done = False
        self.finished = False  # max_episodes reached
        self.ret = 0.0
        self.steps = 0
        self.last_info: dict[str, Any] = {}
        self.last_outcome = ""
        self.results: list[EpisodeMetrics] = []
        self._held: dict[str, float] = {}  # key -> time of the next repeat
        self.message = ""
        self.start_episode()

    # ------------------------------------------------------------------ episodes
    def start_episode(self) -> None:
        """Reset the env with the next episode seed and begin recording it."""
        seed = episode_seeds(self.seed, self.episode_index + 1)[-1]
        state, info = self.env.reset(seed=seed)
        self.recorder.begin_episode(seed, self._draw.frame(self.env), state)
        self.done = False
        self.ret = 0.0
        self.steps = 0
        self.last_info = info

    def restart(self) -> None:
        """Abandon the current episode (not saved) and start a fresh one with a new seed."""
        if self.recorder.in_episode:
            self.recorder.discard_episode()
            self.episode_index += 1
        self.message = "episode abandoned"
        self.start_episode()

    def act(self, action: int) -> None:
        """Apply one action and record the transition."""
        if self.done or self.finished:
            return
        state, reward, terminated, truncated, info = self.env.step(int(action))
        self.recorder.add_step(
            action, reward, terminated, truncated, self._draw.frame(self.env), state, info
        )
        self.ret += float(reward)
        self.steps += 1
        self.last_info = info
        if terminated or truncated:
            self.done = True
            self.results.append(self.recorder.end_episode())
            self.episode_index += 1
            self.last_outcome = (
                "success"
                if info["is_success"]
                else "out of sight"
                if info["out_of_sight"]
                else "timeout"
            )
            self._held.clear()
            if self.max_episodes is not None and len(self.results) >= self.max_episodes:
                self.finished = True

    # ------------------------------------------------------------------ keys
    def key_down(self, key: str, now: float) -> None:
        """A key was pressed (``now``: a monotonic time in seconds)."""
        if key in KEY_ACTIONS:
            if self.finished:
                return
            if self.done:
                self.start_episode()  # the press that starts an episode does not move
                return
            self.act(KEY_ACTIONS[key])
            if key != "space" and not self.done:
                self._held[key] = now + REPEAT_DELAY_S
        elif key == "return" and self.done and not self.finished:
            self.start_episode()
        elif key == "r" and not self.finished:
            self.restart()
        elif key == "s":
            self.save()

    def key_up(self, key: str) -> None:
        """A key was released."""
        self._held.pop(key, None)

    def tick(self, now: float) -> None:
        """Emit the repeats of held arrow keys due by ``now`` (call once per frame)."""
        period = 1.0 / self.repeat_hz
        for key in list(self._held):
            while key in self._held and self._held[key] <= now and not self.done:
                self._held[key] += period
                self.act(KEY_ACTIONS[key])

    # ------------------------------------------------------------------ output
    def save(self) -> Path | None:
        """Write everything recorded so far, the current episode included; None if nothing."""
        if self.recorder.n_episodes == 0 and not self.steps:
            self.message = "nothing to save yet"
            return None
        data = self.recorder.dataset(include_unfinished=not self.done)
        save_demos(data, self.out)
        self.message = f"saved {data.n_transitions} transitions to {self.out.name}"
        return self.out

    def status_lines(self) -> list[str]:
        """The text the window shows under the scene."""
        info = self.last_info
        force = info.get("force_n", 0.0) * 1e6
        depth = info.get("indentation_um", 0.0)
        polar = info.get("polar_angle_deg", 0.0)
        state = f"{self.last_outcome}, press an arrow or Enter" if self.done else "running"
        if self.finished:
            state = f"{self.last_outcome}; all {self.max_episodes} episodes done"
        return [
            f"episode {self.episode_index + (0 if self.done else 1)}  step {self.steps}"
            f"  return {self.ret:.2f}  [{state}]",
            f"F_I {force:.3f} uN   d {depth:.2f} um   polar {polar:.1f} deg",
            f"recorded {self.recorder.n_episodes} episodes, {self.recorder.n_transitions}"
            f" transitions   {self.message}",
        ]

    def close(self) -> None:
        """Close the env."""
        self.env.close()


class TeleopApp:
    """The pygame window of ``cellsim play`` around a :class:`TeleopSession`.

    Parameters
    ----------
    session : TeleopSession
    scale : float, default 2
        Window size relative to the 400×400 colour view.
    fps : int, default 30
        Frames per second of the window loop.
    clock : callable, optional
        Monotonic time source in seconds (tests inject one).
    """

    def __init__(
        self,
        session: TeleopSession,
        scale: float = 2.0,
        fps: int = 30,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        from cellsim.errors import require

        self.pygame = pg = require("pygame", "play")
        if not scale > 0:
            raise ValueError(f"scale = {scale!r} must be > 0")
        self.session = session
        self.fps = int(fps)
        self.now = clock
        pg.display.init()
        pg.font.init()
        frame = session.env.render()
        self.view_px = (int(frame.shape[1] * scale), int(frame.shape[0] * scale))
        self.screen = pg.display.set_mode((self.view_px[0], self.view_px[1] + STATUS_HEIGHT_PX))
        pg.display.set_caption("cellsim play: arrow keys move the pipette, Esc saves and quits")
        self.font = pg.font.Font(None, 26)
        self._keys = {
            pg.K_UP: "up",
            pg.K_DOWN: "down",
            pg.K_LEFT: "left",
            pg.K_RIGHT: "right",
            pg.K_SPACE: "space",
            pg.K_RETURN: "return",
            pg.K_KP_ENTER: "return",
            pg.K_r: "r",
            pg.K_s: "s",
        }
        self._timer = pg.time.Clock()
        self.running = True

    def handle(self, event: Any) -> None:
        """Apply one pygame event to the session."""
        pg = self.pygame
        if event.type == pg.QUIT or (event.type == pg.KEYDOWN and event.key == pg.K_ESCAPE):
            self.running = False
        elif event.type == pg.KEYDOWN and event.key in self._keys:
            self.session.key_down(self._keys[event.key], self.now())
        elif event.type == pg.KEYUP and event.key in self._keys:
            self.session.key_up(self._keys[event.key])

    def draw(self) -> None:
        """Draw the scene and the status panel."""
        pg = self.pygame
        frame = self.session.env.render()
        surface = pg.surfarray.make_surface(np.ascontiguousarray(np.transpose(frame, (1, 0, 2))))
        self.screen.fill((16, 16, 20))
        self.screen.blit(pg.transform.smoothscale(surface, self.view_px), (0, 0))
        for k, line in enumerate(self.session.status_lines()):
            text = self.font.render(line, True, (235, 235, 235))
            self.screen.blit(text, (10, self.view_px[1] + 8 + 28 * k))
        pg.display.flip()

    def run(self, max_frames: int | None = None) -> Path | None:
        """Loop until Esc or the window closes (or ``max_frames``); save and return the path."""
        pg = self.pygame
        frames = 0
        try:
            while self.running and (max_frames is None or frames < max_frames):
                for event in pg.event.get():
                    self.handle(event)
                self.session.tick(self.now())
                self.draw()
                if self.session.finished:
                    self.running = False
                frames += 1
                if max_frames is None:
                    self._timer.tick(self.fps)
            return self.session.save()
        finally:
            pg.display.quit()
