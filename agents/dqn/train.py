"""Two-step DQN training with prior knowledge (the paper, Sections II-C and III).

CleanRL-style: :func:`train` reads top to bottom — set up a :class:`Run`, then step 0, step 1
and step 2, each its own function — and the pieces it uses are small objects with their own
tests: the agent (:class:`agents.dqn.agent.DQNAgent`), the training reward
(:class:`agents.dqn.reward.TrainingReward`), the scene curriculum
(:class:`agents.dqn.curriculum.SceneCurriculum`) and what happens around the step 2 loop
(:mod:`agents.dqn.callbacks`: greedy evaluations and ``best.pt``, the snapshot ensemble, the
force budget, the losses log, checkpoints, the wall-clock cap).

* **Step 0** (``state_estimator``, the ``fast`` pixel recipe): ``estimator_updates`` updates fit
  a CNN to read the state vector from the demonstrations' frames
  (:func:`agents.dqn.estimator.fit_estimator`); from then on the agent's observations are its
  stacked estimates (:class:`agents.dqn.estimator.EstimatedStateEnv`), the demonstrations'
  included.
* **Step 1** (``prior_step1``): ``pretrain_updates`` updates on batches of demonstrations only.
* **Step 2**: ε-greedy interaction from step 1's network: ``learning_starts`` observation
  frames, then one update every ``train_frequency`` env steps on a batch that mixes the
  agent's replay and (``prior_step2``) a share of demonstrations, until ``train_episodes`` or
  ``train_env_steps``. ε anneals over ``epsilon_anneal_frames``; the learning rate falls over
  the step 2 budget (``lr_end_fraction``). A truncated episode bootstraps from its final
  observation; a terminated one (success, out of sight) does not.

Every budget and schedule counts updates, env steps or episodes, never time: the same
configuration and seed give the same weights on any machine (on one torch thread, the
default). ``max_minutes`` (``cellsim train --minutes``) is an optional cap on the wall time.
Every ``checkpoint_interval`` updates (in step 2 at the next episode start) ``DIR/model.pt``
and ``DIR/replay.npz`` are written atomically; ``resume`` continues from there, and a run
killed and resumed ends with the weights of one that was not.
"""

from __future__ import annotations

import json
import math
import shutil
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

import cellsim
from agents.dqn.agent import DQNAgent
from agents.dqn.buffers import FrameReplay, MixedSampler
from agents.dqn.callbacks import (
    CheckpointSchedule,
    ForceBudget,
    GreedyEvaluation,
    LossLog,
    SnapshotEnsemble,
    WallClock,
)
from agents.dqn.checkpoint import CHECKPOINT_FORMAT, DQNPolicy, load_checkpoint, save_checkpoint
from agents.dqn.config import TrainConfig, resolve_threads
from agents.dqn.curriculum import SceneCurriculum
from agents.dqn.demonstrations import (
    Demonstrations,
    budget_reference_n,
    demo_levels,
    load_demonstrations,
    random_levels,
    with_stroke_memory,
)
from agents.dqn.estimator import EstimatedStateEnv, StateEstimator, estimated_states, fit_estimator
from agents.dqn.logging import MetricsLogger
from agents.dqn.plan import print_plan
from agents.dqn.reward import TrainingReward
from agents.dqn.schedules import EpsilonSchedule
from agents.dqn.tip_reader import TipReader, pipettes_of
from cellsim.errors import CellsimError
from cellsim.fileio import atomic_path, atomic_write_text

__all__ = ["Progress", "Run", "TrainResult", "step0", "step1", "step2", "train"]

SUCCESS_WINDOW = 100
"""Episodes in the running success rate of the summary (the paper averages per 100)."""


@dataclass(frozen=True)
class TrainResult:
    """What :func:`train` produced.

    Attributes
    ----------
    out_dir : pathlib.Path
        Run directory.
    checkpoint : pathlib.Path
        ``out_dir / "model.pt"``.
    summary : dict
        Content of ``summary.json``: counters, throughput, time split, last-100 metrics.
    """

    out_dir: Path
    checkpoint: Path
    summary: dict[str, Any]

    @property
    def policy_path(self) -> Path:
        """The network to deploy: ``best.pt`` if the run kept one, else ``model.pt``."""
        best = self.out_dir / "best.pt"
        return best if best.is_file() else self.checkpoint


@dataclass
class Progress:
    """How far a run is: its phase and counts (saved in every checkpoint's ``counters``)."""

    phase: str = "pretrain"  # "pretrain" (step 1), "interact" (step 2) or "done"
    updates: int = 0
    pretrain_updates: int = 0
    env_steps: int = 0
    episodes: int = 0
    wall_s: float = 0.0


@dataclass
class EpisodeTotals:
    """Sums over the running episode's steps (Eq. 5's return, force, indentation)."""

    ret: float = 0.0
    force_n: float = 0.0
    indentation_um: float = 0.0
    steps: int = 0

    def add(self, reward: float, info: Mapping[str, Any]) -> None:
        """Fold in one step."""
        self.ret += float(reward)
        self.force_n += float(info["force_n"])
        self.indentation_um += float(info["indentation_um"])
        self.steps += 1


class _Timer:
    """Accumulated wall time per named section (where the time goes)."""

    def __init__(self) -> None:
        self.totals: dict[str, float] = {}

    def add(self, name: str, t0: float) -> float:
        now = time.perf_counter()
        self.totals[name] = self.totals.get(name, 0.0) + now - t0
        return now


def train(
    cfg: TrainConfig,
    out_dir: str | Path,
    demos: str | Path | Mapping[str, np.ndarray] | None = None,
    resume: bool = False,
    progress: bool = False,
    tensorboard: bool = False,
    log: Callable[[str], None] | None = None,
    max_minutes: float | None = None,
) -> TrainResult:
    """Run (or resume) the two-step training.

    Parameters
    ----------
    cfg : TrainConfig
        Hyperparameters. On ``resume`` the checkpoint's configuration is used instead.
    out_dir : path
        Run directory (created once the inputs are checked).
    demos : path or mapping, optional
        Demonstrations ``.npz`` (or its arrays); required when the variant uses prior knowledge.
    resume : bool, default False
        Continue from ``out_dir/model.pt``.
    progress : bool, default False
        Print a progress line on stderr every 30 s (through ``log``).
    tensorboard : bool, default False
        Also log to TensorBoard (``cellsim[tensorboard]``).
    log : callable, optional
        Receives one-line status messages, the plan first (default: silent).
    max_minutes : float, optional
        Cap on the run's wall time over all its invocations [min]; step 2 stops as long before
        it as the last greedy evaluation took, for the final one.

    Returns
    -------
    TrainResult
        Paths and the summary.

    Raises
    ------
    CellsimError
        Missing or unsuitable demonstrations, an existing run without ``resume``, a bad
        checkpoint.
    """
    say = log or (lambda _msg: None)
    out = Path(out_dir)
    ckpt = _checkpoint_to_resume(out, resume)
    if ckpt is not None:
        saved = TrainConfig.from_dict(ckpt["config"])
        if saved != cfg:
            say("resume: using the configuration stored in the checkpoint")
        cfg = saved
        if ckpt["counters"].get("phase") == "done":
            say(f"resume: {out} holds a finished run; nothing to do")
            summary_path = out / "summary.json"
            summary = json.loads(summary_path.read_text()) if summary_path.is_file() else {}
            return TrainResult(out_dir=out, checkpoint=out / "model.pt", summary=summary)
    if cfg.uses_demos and demos is None:
        raise CellsimError(f"variant {cfg.variant!r} needs demonstrations: pass --demos PATH")
    found = load_demonstrations(demos, cfg) if demos is not None else None
    created = not out.exists()
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CellsimError(f"cannot create the run directory {out}: {exc.strerror}") from None
    try:
        run = Run(cfg, out, found, ckpt, tensorboard, say, max_minutes, progress)
    except CellsimError:  # refused on its input: leave no half-made run folder behind
        if created:
            shutil.rmtree(out, ignore_errors=True)
        raise
    try:
        print_plan(run, say)
        step0(run)
        step1(run)
        step2(run)
        return run.finish()
    finally:
        run.close()


def _checkpoint_to_resume(out: Path, resume: bool) -> dict[str, Any] | None:
    ckpt_path = out / "model.pt"
    if not resume:
        if ckpt_path.exists():
            raise CellsimError(
                f"{out} already holds a run (model.pt): use --resume or another --out"
            )
        return None
    if not ckpt_path.is_file():
        raise CellsimError(f"--resume: no checkpoint {ckpt_path} to resume from")
    return load_checkpoint(ckpt_path)


class Run:
    """Everything one training run holds: env, agent, buffers, the callbacks, its files.

    Built by :func:`train`; :func:`step0`, :func:`step1` and :func:`step2` advance it.
    """

    def __init__(
        self,
        cfg: TrainConfig,
        out: Path,
        demos: Demonstrations | None,
        ckpt: Mapping[str, Any] | None,
        tensorboard: bool,
        say: Callable[[str], None],
        max_minutes: float | None,
        show_progress: bool = False,
    ) -> None:
        self.cfg, self.out, self.say, self.show_progress = cfg, out, say, show_progress
        self.threads = resolve_threads(cfg.torch_threads)
        torch.set_num_threads(self.threads)
        # one numpy Generator for every draw of the run, torch's seed for the network init
        self.rng = np.random.default_rng(cfg.seed)
        torch.manual_seed(cfg.seed)
        self._make_env_and_agent()
        self.reward = TrainingReward.of(cfg)
        self.demos = demos
        self.demo_data = self._training_demonstrations()
        self.demo_buf = (
            self.demo_buffer(self.demo_data, cfg.obs_mode)
            if self.demo_data is not None and self.estimator is None
            else None
        )
        frame_shape = self.obs_shape[1:] if cfg.stack > 1 else self.obs_shape
        self.replay = FrameReplay(
            cfg.buffer_size,
            frame_shape,
            cfg.stack,
            self.env.observation_space.dtype,
            cfg.gamma,
            cfg.n_step,
        )
        self.curriculum = SceneCurriculum(cfg.hard_start_fraction, cfg.replay_failed_fraction)
        self.budget = ForceBudget(None)
        self.ensemble = SnapshotEnsemble(cfg.ensemble_size, out / "snapshots.pt")
        self.evaluator = GreedyEvaluation(cfg, out / "best.pt", self.budget, self.ensemble)
        self.progress = Progress(phase="pretrain" if cfg.prior_step1 else "interact")
        self.ckpt = ckpt
        self.scene: int | None = None  # the episode a checkpoint at an episode start resumes
        if ckpt is not None:
            self._restore(ckpt)
        self._set_force_budget()
        self._write_levels()
        resumed = ckpt is not None
        self.logger = MetricsLogger(
            out,
            tensorboard=tensorboard,
            resume_episodes=self.progress.episodes if resumed else None,
            resume_updates=self.progress.updates if resumed else None,
        )
        self.clock = WallClock(max_minutes, self.progress.wall_s)
        self.losses = LossLog(cfg.log_interval)
        self.checkpoints = CheckpointSchedule(cfg.checkpoint_interval, self.progress.updates)
        self.epsilon = EpsilonSchedule(
            cfg.epsilon_start, cfg.epsilon_end, cfg.epsilon_anneal_frames, cfg.learning_starts
        )
        self.timer = _Timer()
        self.recent: deque[tuple[bool, bool]] = deque(maxlen=SUCCESS_WINDOW)
        self.ensemble_episodes: list[int] = []

    # ------------------------------------------------------------------ set-up
    def _make_env_and_agent(self) -> None:
        cfg = self.cfg
        env = cellsim.make_env(**cfg.env_kwargs())
        self.pixel_shape = tuple(env.observation_space.shape)
        # state_estimator: the agent sees the estimator's reading of the frames (fitted in step 0)
        self.estimator = StateEstimator(cfg.stack) if cfg.state_estimator else None
        self.tip_reader = TipReader(pipettes_of(cfg.env_kwargs())) if cfg.tip_reader else None
        if self.estimator is not None:
            env = EstimatedStateEnv(
                env,
                self.estimator,
                cfg.stack,
                turn_threshold_deg=cfg.turn_threshold_deg,
                tip_reader=self.tip_reader,
            )
        self.env = env
        self.obs_shape = tuple(env.observation_space.shape)
        n_actions = int(env.action_space.n)
        self.agent = DQNAgent(cfg.network, self.obs_shape, n_actions, cfg)
        self.env_spec = {
            "env_id": cellsim.ENV_ID,
            "obs_mode": cfg.obs_mode,
            "stack": cfg.stack,
            "obs_shape": list(self.pixel_shape),  # what the env gives the policy
            "n_actions": n_actions,
            "env_kwargs": cfg.env_kwargs(),
            # state_estimator: the Q-network's input, the stacked estimates
            **({"q_obs_shape": list(self.obs_shape)} if self.estimator is not None else {}),
        }

    def _training_demonstrations(self) -> dict[str, np.ndarray] | None:
        """The demonstrations rewarded as the agent is, with the stroke memory if it sees one."""
        if not self.cfg.uses_demos or self.demos is None:
            return None
        data = self.reward.demonstrations(self.demos.data, self.demos.source)
        if self.cfg.stroke_memory:
            data = with_stroke_memory(data, self.demos.source)
        return data

    def demo_buffer(self, data: Mapping[str, np.ndarray], obs_mode: str) -> FrameReplay:
        """The demonstration buffer of ``data`` as the agent observes them."""
        cfg = self.cfg
        cost_key = "excess_force_n" if self.reward.stores_cost else None
        try:
            buf = FrameReplay.from_demos(
                data, obs_mode, cfg.stack, cfg.gamma, cfg.n_step, cost_key=cost_key
            )
        except ValueError as exc:
            raise CellsimError(f"demonstrations {self.demos.source}: {exc}") from None
        frame_shape = self.obs_shape[1:] if cfg.stack > 1 else self.obs_shape
        if buf.frame_shape != frame_shape:
            raise CellsimError(
                f"demonstrations have frames of shape {buf.frame_shape}, the env "
                f"{frame_shape} (obs_mode {cfg.obs_mode!r})"
            )
        return buf

    def _restore(self, ckpt: Mapping[str, Any]) -> None:
        """Continue from a checkpoint: weights, generators, counters, callbacks, replay."""
        counters = dict(ckpt["counters"])
        try:
            self.agent.load_state_dict(ckpt, int(counters["updates"]))
            self.rng.bit_generator.state = ckpt["rng"]["numpy"]
            torch.set_rng_state(ckpt["rng"]["torch"])
        except (KeyError, RuntimeError, ValueError, TypeError) as exc:
            raise CellsimError(f"{self.out / 'model.pt'} does not match this run: {exc}") from None
        names = Progress.__dataclass_fields__
        self.progress = Progress(**{k: v for k, v in counters.items() if k in names})
        best = self.out / "best.pt"
        if best.is_file():  # best.pt may be newer than the last checkpoint: never lose it
            kept = load_checkpoint(best)["counters"]
            for key in ("best_success", "best_return", "best_episode", "best_over"):
                if key in kept or key in counters:
                    counters[key] = kept.get(key, counters.get(key))
        self.evaluator.load_counters(counters)
        if "force_budget_n" in counters:
            self.budget.budget_n = float(counters["force_budget_n"])
            self.budget.multiplier = float(counters.get("force_multiplier", 0.0))
        self.curriculum.failed.load(ckpt.get("failed_scenes", ()))
        self.ensemble.load()
        self._restore_replay(ckpt)
        self.say(
            f"resume: {self.progress.phase} at update {self.progress.updates}, "
            f"episode {self.progress.episodes}"
        )

    def _restore_replay(self, ckpt: Mapping[str, Any]) -> None:
        path = self.out / "replay.npz"
        if self.progress.phase != "interact" or not path.is_file():
            return
        with np.load(path, allow_pickle=False) as npz:
            if int(npz["env_steps"]) != self.progress.env_steps:
                self.say("resume: replay memory is from another step; starting it empty")
                return
            self.replay.load_state_dict({k: npz[k] for k in npz.files})
        self.scene = ckpt.get("scene")
        self.say(f"resume: replay memory restored ({self.replay.size} frames)")

    def _set_force_budget(self) -> None:
        """force_budget_fraction: the demonstrator on the evaluations' scenes (once per run)."""
        cfg = self.cfg
        if cfg.force_budget_fraction <= 0 or self.budget.active:
            return
        recorder = self.demos.recorder if self.demos is not None and cfg.uses_demos else None
        data = self.demos.data if self.demos is not None else None
        reference, what = budget_reference_n(cfg, recorder, data)
        self.budget.budget_n = cfg.force_budget_fraction * reference
        self.say(
            f"force budget: {1e6 * self.budget.budget_n:.2f} µN per episode"
            f" ({cfg.force_budget_fraction:g} × {what})"
        )

    def _write_levels(self) -> None:
        """The levels of Fig. 5/6 and the configuration (once per run)."""
        path = self.out / "levels.json"
        if path.is_file():
            return
        cfg = self.cfg
        levels = {"random": random_levels(cfg.env_kwargs(), cfg.eval_episodes, cfg.seed)}
        if self.demos is not None and "episode_return" in self.demos.data:
            levels["human"] = demo_levels(self.demos.data)
        atomic_write_text(path, json.dumps(levels, indent=2) + "\n")
        atomic_write_text(self.out / "config.json", json.dumps(cfg.to_dict(), indent=2) + "\n")

    # ------------------------------------------------------------------ during the run
    def counters(self) -> dict[str, Any]:
        """The checkpoint's counters: progress, evaluations, force budget."""
        return {**asdict(self.progress), **self.evaluator.counters(), **self.budget.counters()}

    def budget_used(self) -> float:
        """How much of step 2's budget is used: the larger of its set limits' fractions."""
        cfg, p = self.cfg, self.progress
        used = [0.0]
        if cfg.train_episodes:
            used.append(p.episodes / cfg.train_episodes)
        if cfg.train_env_steps:
            used.append(p.env_steps / cfg.train_env_steps)
        return min(1.0, max(used))

    def update(self, sampler: MixedSampler, epsilon: float) -> None:
        """One update of the agent on a batch of ``sampler``; logs and step 1's checkpoints."""
        cfg, p = self.cfg, self.progress
        t0 = time.perf_counter()
        batch = self.reward.charge(sampler.sample(self.rng), self.budget.multiplier)
        t0 = self.timer.add("sample", t0)
        if cfg.lr_end_fraction < 1.0 and p.phase == "interact":
            used = self.budget_used()
            self.agent.set_learning_rate(
                cfg.learning_rate * (1.0 - (1.0 - cfg.lr_end_fraction) * used)
            )
        stats = self.agent.train_step(batch, cfg.margin_weight)
        self.timer.add("update", t0)
        p.updates += 1
        if p.phase == "pretrain":
            p.pretrain_updates += 1
        means = self.losses.add(stats, p.updates)
        if means is not None:
            self._log_losses(means, epsilon)
        if p.phase == "pretrain" and self.checkpoints.due(p.updates):
            self.save()

    def _log_losses(self, means: Mapping[str, float], epsilon: float) -> None:
        p = self.progress
        now = time.perf_counter()
        last = getattr(
            self, "_last_log", (self.clock.start, p.updates - self.losses.interval, p.env_steps)
        )
        dt = max(now - last[0], 1e-9)
        self.logger.losses(
            {
                "phase": p.phase,
                "update": p.updates,
                **means,
                "epsilon": epsilon,
                "env_steps": p.env_steps,
                "updates_per_s": (p.updates - last[1]) / dt,
                "env_steps_per_s": (p.env_steps - last[2]) / dt,
                "wall_s": self.clock(),
            }
        )
        self._last_log = (now, p.updates, p.env_steps)

    def new_episode(self) -> tuple[np.ndarray, int]:
        """Reset the env to the next scene (a checkpoint's own, once, on resume)."""
        if self.scene is not None:  # the episode a checkpoint was written at the start of
            obs, _ = self.env.reset(seed=self.scene)
            self.replay.reopen()
            scene, self.scene = self.scene, None
            return obs, scene
        obs, scene = self.curriculum.reset(self.env, self.rng)
        self.replay.start_episode(obs)
        return obs, scene

    def end_episode(
        self, totals: EpisodeTotals, info: Mapping[str, Any], scene: int, epsilon: float
    ) -> None:
        """Log a finished episode, update the curriculum, evaluate when due."""
        p = self.progress
        p.episodes += 1
        success, out_of_sight = bool(info["is_success"]), bool(info["out_of_sight"])
        self.recent.append((success, out_of_sight))
        self.curriculum.record(scene, success)
        self.logger.episode(
            {
                "episode": p.episodes,
                "env_step": p.env_steps,
                "update": p.updates,
                "return": totals.ret,
                "success": success,
                "out_of_sight": out_of_sight,
                "total_force_n": totals.force_n,
                "total_indentation_um": totals.indentation_um,
                "steps": totals.steps,
                "epsilon": epsilon,
                "wall_s": self.clock(),
                "seed": scene,
            }
        )
        room = self.clock() + 2 * self.evaluator.last_seconds < self.clock.cap_s
        if self.evaluator.due(p.episodes, p.env_steps) and room:  # and for the final one
            self.evaluate()
        if self.show_progress and self.clock() - getattr(self, "_shown", 0.0) > 30.0:
            self._shown = self.clock()
            rate = np.mean([s for s, _ in self.recent])
            self.say(
                f"step 2: episode {p.episodes}, {p.env_steps:,} env steps, "
                f"{p.updates:,} updates, success {rate:.0%} (last {len(self.recent)})"
            )

    def evaluate(self) -> None:
        """A greedy evaluation on the held-out episodes (best.pt, ensemble, force budget)."""
        t0 = time.perf_counter()
        cfg, net = self.cfg, self.agent.policy_net
        greedy = DQNPolicy(  # sets eval mode; plays the frames through the estimator if any
            net,
            cfg.obs_mode,
            cfg.stack,
            threads=None,
            estimator=self.estimator,
            turn_threshold_deg=cfg.turn_threshold_deg,
            read_tip=cfg.tip_reader,
        )
        where = {"episode": self.progress.episodes, "update": self.progress.updates}
        row = self.evaluator(greedy, net, where, self.save_best)
        net.train()
        self.logger.evaluation({**row, "wall_s": self.clock()})
        self.timer.add("evaluate", t0)

    # ------------------------------------------------------------------ files
    def network_checkpoint(self) -> dict[str, Any]:
        """What ``best.pt`` holds besides the network: config, env spec, estimator, counters."""
        return {
            "config": self.cfg.to_dict(),
            "env_spec": self.env_spec,
            "network": self.agent.policy_net.state_dict(),
            **({"estimator": self.estimator.state_dict()} if self.estimator is not None else {}),
            "counters": self.counters(),
            "cellsim_version": cellsim.__version__,
        }

    def save_best(self) -> None:
        """Write the current network as ``best.pt``."""
        save_checkpoint(self.out / "best.pt", self.network_checkpoint())

    def save(self, scene: int | None = None) -> None:
        """Write ``model.pt`` (and in step 2 ``replay.npz``); ``scene``: the episode just begun."""
        t0 = time.perf_counter()
        p = self.progress
        p.wall_s = self.clock()
        if p.phase == "interact":
            with atomic_path(self.out / "replay.npz") as tmp, open(tmp, "wb") as fh:
                np.savez(fh, env_steps=np.int64(p.env_steps), **self.replay.state_dict())
        save_checkpoint(
            self.out / "model.pt",
            {
                **self.network_checkpoint(),
                **self.agent.state_dict(),
                "rng": {"numpy": self.rng.bit_generator.state, "torch": torch.get_rng_state()},
                "failed_scenes": self.curriculum.failed.seeds(),
                **({"scene": scene} if scene is not None else {}),
            },
        )
        self.logger.flush()
        self.timer.add("checkpoint", t0)

    def finish(self) -> TrainResult:
        """The final evaluation and ensemble, the last checkpoint and ``summary.json``."""
        p = self.progress
        if self.cfg.eval_interval_episodes and p.phase == "interact":
            self.evaluate()  # the final network competes too
        if self.cfg.ensemble_size > 1 and self.ensemble.snapshots and p.phase == "interact":
            members, before = self.ensemble.members(self.agent.policy_net, p.updates)
            save_checkpoint(
                self.out / "best.pt", {**self.network_checkpoint(), "ensemble": members}
            )
            self.ensemble_episodes = [p.episodes, *before][: len(members)]
        p.phase = "done"
        self.save()
        self.close()
        if self.estimator is not None:  # the estimator's share of the env time, its own section
            seconds = self.env.estimate_seconds
            self.timer.totals["estimate"] = seconds
            self.timer.totals["env"] = self.timer.totals.get("env", 0.0) - seconds
        summary = self.summary()
        atomic_write_text(self.out / "summary.json", json.dumps(summary, indent=2) + "\n")
        self.say(
            f"done: {p.episodes} episodes, {p.env_steps} env steps, {p.updates} updates in"
            f" {p.wall_s / 60:.1f} min → {self.out / 'model.pt'}"
        )
        return TrainResult(out_dir=self.out, checkpoint=self.out / "model.pt", summary=summary)

    def close(self) -> None:
        """Close the log files and envs (also after an error or an interrupt); once."""
        if getattr(self, "_closed", False):
            return
        self._closed = True
        self.logger.close()
        self.env.close()
        self.evaluator.close()

    def summary(self) -> dict[str, Any]:
        """Counters, throughput, where the time went and the last 100 episodes' rates."""
        totals, cfg = self.timer.totals, self.cfg

        def rate(n: str, t: str) -> float | None:
            return totals[n] / totals[t] if totals.get(t) else None

        sections = (
            "step0",
            "act",
            "env",
            "estimate",
            "store",
            "sample",
            "update",
            "checkpoint",
            "evaluate",
        )
        recent = self.recent
        summary = {
            "format": CHECKPOINT_FORMAT,
            "variant": cfg.variant,
            "obs_mode": cfg.obs_mode,
            "seed": cfg.seed,
            # JSON has no infinity: a run without evaluations reports best_return as null
            "counters": {
                k: None if isinstance(v, float) and not math.isfinite(v) else v
                for k, v in self.counters().items()
            },
            "stopped_by_time_limit": self.clock.stopped,
            "torch_threads": self.threads,
            "pretrain_updates_per_s": rate("pretrain_count", "pretrain_wall"),
            "interact_env_steps_per_s": rate("interact_steps", "interact_wall"),
            "interact_updates_per_s": rate("interact_updates", "interact_wall"),
            "time_s": {k: round(totals.get(k, 0.0), 3) for k in sections},
            "last_100_success_rate": float(np.mean([s for s, _ in recent])) if recent else None,
            "last_100_out_of_sight_rate": float(np.mean([o for _, o in recent]))
            if recent
            else None,
        }
        if self.ensemble_episodes:
            summary["ensemble_episodes"] = self.ensemble_episodes  # the final network's first
        return summary


def step0(run: Run) -> None:
    """Step 0 (``state_estimator``): fit the state estimator to the demonstrations' frames."""
    if run.estimator is None:
        return
    cfg, data = run.cfg, run.demo_data
    assert data is not None
    t0 = time.perf_counter()
    moments = None  # the demonstrations' frame moments, if step 0 ran here
    if run.ckpt is not None and "estimator" in run.ckpt:
        try:
            run.estimator.load_state_dict(run.ckpt["estimator"])
        except (RuntimeError, TypeError) as exc:
            raise CellsimError(
                f"{run.out / 'model.pt'}: its estimator does not match: {exc}"
            ) from None
    else:
        run.say(
            f"step 0: fitting the state estimator to {len(data['frames'])} frames,"
            f" {cfg.estimator_updates} updates"
        )
        fit = fit_estimator(
            data, run.rng, stack=cfg.stack, max_updates=cfg.estimator_updates, log=run.say
        )
        run.estimator.load_state_dict(fit.estimator.state_dict())
        moments = fit.moments
        report = {"updates": fit.updates, "seconds": round(fit.seconds, 1), **fit.validation}
        atomic_write_text(run.out / "estimator.json", json.dumps(report, indent=2) + "\n")
        v = fit.validation
        run.say(
            f"step 0: {fit.updates} updates in {fit.seconds / 60:.1f} min; held-out frames:"
            f" polar body {v['polar_mae_deg']:.2f}°, indentation"
            f" {v['indentation_mae_um']:.2f} µm, turned {v['turned_accuracy']:.1%} right"
        )
    run.estimator.eval()
    if cfg.prior_step1 or cfg.prior_step2:  # the demonstrations as the agent would see them
        states = estimated_states(
            run.estimator,
            data["frames"],
            data["episode_start"],
            turn_threshold_deg=cfg.turn_threshold_deg,
            moments=moments,
            tip_reader=run.tip_reader,
        )
        run.demo_buf = run.demo_buffer({**data, "states": states}, "state")
    run.timer.add("step0", t0)
    if run.ckpt is None:
        run.save()  # a kill in step 1 keeps the fitted estimator


def step1(run: Run) -> None:
    """Step 1: ``pretrain_updates`` updates on the demonstrations alone, no env interaction."""
    cfg, p = run.cfg, run.progress
    if p.phase != "pretrain":
        return
    assert run.demo_buf is not None
    sampler = MixedSampler(None, run.demo_buf, cfg.batch_size, 1.0)
    run.say(
        f"step 1: {cfg.pretrain_updates} updates on {run.demo_buf.n_transitions}"
        f" demonstrations ({run.threads} torch thread{'s' if run.threads != 1 else ''})"
    )
    t0, u0 = time.perf_counter(), p.pretrain_updates
    while p.pretrain_updates < cfg.pretrain_updates and not run.clock.out_of_time():
        run.update(sampler, cfg.epsilon_start)
    run.timer.totals["pretrain_wall"] = time.perf_counter() - t0
    run.timer.totals["pretrain_count"] = p.pretrain_updates - u0
    if not run.clock.stopped:
        p.phase = "interact"
        run.save()


def step2(run: Run) -> None:
    """Step 2: ε-greedy interaction, each batch mixed with demonstrations, to the budget."""
    cfg, p, env, agent, timer = run.cfg, run.progress, run.env, run.agent, run.timer
    if p.phase != "interact" or run.clock.stopped:
        return
    sampler = MixedSampler(
        run.replay, run.demo_buf if cfg.prior_step2 else None, cfg.batch_size, cfg.demo_fraction
    )
    run.say(
        f"step 2: interacting ({sampler.n_agent} agent + {sampler.n_demo} demonstration"
        " samples per batch)"
    )
    t_phase, s0, u0 = time.perf_counter(), p.env_steps, p.updates
    obs, scene = run.new_episode()
    totals = EpisodeTotals()
    while run.budget_used() < 1.0 and not run.clock.out_of_time(run.evaluator.last_seconds):
        t0 = time.perf_counter()
        epsilon = run.epsilon(p.env_steps)
        action = agent.act(obs, epsilon, run.rng)
        t0 = timer.add("act", t0)
        next_obs, reward, terminated, truncated, info = env.step(action)
        t0 = timer.add("env", t0)
        stored, cost = run.reward.step(reward, info)
        run.replay.add(action, stored, next_obs, terminated, truncated, cost)
        timer.add("store", t0)
        p.env_steps += 1
        totals.add(reward, info)
        if terminated or truncated:
            run.end_episode(totals, info, scene, epsilon)
            t0 = time.perf_counter()
            obs, scene = run.new_episode()
            totals = EpisodeTotals()
            timer.add("env", t0)
        else:
            obs = next_obs
        if p.env_steps > cfg.learning_starts and p.env_steps % cfg.train_frequency == 0:
            run.update(sampler, epsilon)
        if totals.steps == 0 and run.checkpoints.due(p.updates):
            run.save(scene)  # at an episode's start: a resumed run goes on exactly from here
    timer.totals["interact_wall"] = time.perf_counter() - t_phase
    timer.totals["interact_steps"] = p.env_steps - s0
    timer.totals["interact_updates"] = p.updates - u0
