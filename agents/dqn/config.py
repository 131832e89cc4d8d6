"""Training configuration of the DQN agent: one frozen dataclass, two presets, TOML and ``--set``.

:class:`TrainConfig` holds every hyperparameter of the two-step training; each field's help text
(``TrainConfig.describe()``, printed by ``cellsim train --help-params``) says what it is, its unit
and the paper's value. Presets:

* ``paper``: the paper's settings (Section III) — 4×80×80 pixels, the Fig. 4 network, step 1 =
  1,000,000 updates on the demonstrations, step 2 = 9,000 episodes with 5,000 observation frames,
  ε 0.2 → 0.0001 over 200,000 frames, replay 50,000, batch 64 with 40% demonstrations. The paper
  does not give the learning rate, discount or target-update period; the values here are the
  usual DQN ones and are marked as assumptions.
* ``fast``: settings tuned to reach the success goals quickest on a 2-core CPU (n-step returns,
  Double DQN, the DQfD margin loss, a shorter step 1, fewer and — for state observations —
  larger updates per env step, demonstrations from the probing expert, a decaying learning rate
  and the best greedy network kept as ``best.pt``; for state observations also 1,000
  demonstration episodes, half the episodes drawn among the scenes that start far from the
  target, failed scenes replayed in 30% of the others, advantage-learning targets and the
  env's stroke memory in the state vector). For pixel observations ``fast`` first fits a state
  estimator to the demonstrations' frames (step 0, ``state_estimator``) and then trains as the
  state preset does on its estimates, with a stroke memory kept from them.

A configuration is built as preset → TOML file → ``--set key=value`` overrides
(:func:`build_config`).
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import os
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from cellsim.errors import CellsimError
from cellsim.task import RewardWeights

__all__ = [
    "DEMO_POLICIES",
    "PRESETS",
    "TUNED_UPDATES",
    "VARIANTS",
    "TrainConfig",
    "budget_hint",
    "build_config",
    "load_toml",
    "parse_overrides",
    "preset",
    "resolve_threads",
]


def _f(default: Any, help: str) -> Any:
    if isinstance(default, list | dict):
        raise TypeError("mutable default")
    return field(default=default, metadata={"help": help})


DEMO_POLICIES: tuple[str, ...] = ("expert", "probing-expert", "noisy-expert")
"""The scripted operators ``demo_policy`` can name (they record demonstrations, replay scenes)."""

VARIANTS: dict[str, tuple[bool, bool]] = {
    "dqn": (False, False),
    "step1": (True, False),
    "step2": (False, True),
    "both": (True, True),
}
"""The four variants of the paper's comparison: name → (prior in step 1, prior in step 2)."""


@dataclass(frozen=True)
class TrainConfig:
    """Every hyperparameter of the two-step DQN training (defaults: the ``paper`` preset).

    Field help texts are in each field's ``metadata["help"]``; :meth:`describe` lists them.
    """

    # --- observation and network
    obs_mode: str = _f("pixels", "observation: 'pixels' (stacked 80×80 frames) or 'state'")
    stack: int = _f(4, "frames stacked per observation (paper: 4)")
    network: str = _f(
        "paper", "Q-network: 'paper' (Fig. 4), 'nature' (Nature DQN), 'small' (2013 DQN) or 'mlp'"
    )
    hidden_sizes: tuple[int, ...] = _f((256, 256), "hidden widths of the 'mlp' network")
    state_delta_scale: float = _f(
        0.0, "'mlp': also feed the differences of stacked state vectors times this; 0 = off"
    )
    dueling: bool = _f(False, "dueling head: separate value and advantage streams (Wang 2016)")
    state_estimator: bool = _f(
        False,
        "pixels: before step 1 (step 0), fit a CNN to read the state vector and whether the"
        " cell turned from each stack of frames, supervised by the demonstrations' states; the"
        " Q-network ('mlp') then acts on the last `stack` estimates with a stroke memory kept"
        " from them (agents.dqn.estimator). The frames stay all the agent sees",
    )
    estimator_time_min: float = _f(
        12.0, "state_estimator: wall-clock minutes of step 0, counted in time_limit_min; 0 = none"
    )
    estimator_updates: int = _f(0, "state_estimator: most step 0 updates; 0 = no limit")
    estimator_batch_size: int = _f(128, "state_estimator: frame stacks per step 0 update")
    estimator_learning_rate: float = _f(
        1e-3, "state_estimator: Adam's step 0 rate at the start (falls linearly to a tenth)"
    )
    estimator_tune_interval: int = _f(
        0,
        "state_estimator: in step 2, one more estimator update every this many env steps, on"
        " the frames the agent visits (labelled by the simulator) and the demonstrations'"
        " half and half; 0 = the estimator stays as step 0 left it",
    )
    estimator_tune_batch_size: int = _f(
        64, "state_estimator: frame stacks per step 2 estimator update (half visited)"
    )
    estimator_tune_capacity: int = _f(
        20_000, "state_estimator: visited frame stacks kept for those updates (one in two)"
    )
    turn_threshold_deg: float = _f(
        0.0,
        "state_estimator: the stroke memory takes a move to have turned the cell when the"
        " polar body's direction about the cell's centre, read from the last two frames'"
        " moments, changed by more than this [deg]; 0 = the estimator's learned classifier",
    )
    tip_reader: bool = _f(
        False,
        "state_estimator: within 12 µm of the field of view's edges, the tip's position and"
        " edge_margin are read from the newest frame by matching the injection pipette's known"
        " shape (agents.dqn.tip_reader, within about 0.5 µm) instead of the estimator's",
    )
    # --- environment
    randomize: bool = _f(True, "draw the cell mechanics from the paper's ranges at every reset")
    max_episode_steps: int = _f(500, "step limit of an episode (truncation, paper: 500)")
    stroke_memory: bool = _f(
        False,
        "state observations: append the env's stroke memory (the depth that last turned the "
        "cell, its contact normal, the deepest press since)",
    )
    # --- prior knowledge
    prior_step1: bool = _f(True, "step 1: pretrain on the demonstrations alone")
    prior_step2: bool = _f(True, "step 2: keep a share of demonstrations in every batch")
    demo_episodes: int = _f(200, "episodes recorded with demo_policy when --demos is not given")
    demo_policy: str = _f(
        "expert", "policy recording the demonstrations: expert, probing-expert or noisy-expert"
    )
    # --- step 1
    pretrain_updates: int = _f(1_000_000, "step 1 updates on the demonstrations (paper: 1e6)")
    # --- step 2 budget (the first limit reached ends training; 0 = no limit)
    train_episodes: int = _f(9000, "step 2 episodes (paper: 9000); 0 = no limit")
    train_env_steps: int = _f(0, "step 2 env steps; 0 = no limit")
    time_limit_min: float = _f(
        0.0,
        "wall-clock limit of the whole run [min], every step and the final held-out evaluation"
        " (step 2 stops as long before as the last evaluation took, and skips one that would"
        " leave no room for the final one); 0 = none",
    )
    # --- step 2 exploration and replay
    learning_starts: int = _f(5000, "observation frames before step 2 updates (paper: 5000)")
    epsilon_start: float = _f(0.2, "ε during observation and at the start of annealing (0.2)")
    epsilon_end: float = _f(0.0001, "ε after annealing (paper: 0.0001)")
    epsilon_anneal_frames: int = _f(200_000, "frames over which ε falls (paper: 200000)")
    buffer_size: int = _f(50_000, "replay memory size in frames ≈ transitions (paper: 50000)")
    batch_size: int = _f(64, "transitions per update (paper: 64)")
    demo_fraction: float = _f(0.4, "share of demonstrations per step 2 batch (paper: 0.4)")
    replay_failed_fraction: float = _f(
        0.0,
        "share of step 2 episodes that replay the scene of a failed training episode not yet"
        " solved (same seed: cell, mechanics, start); 0 = off, every episode new (the paper)",
    )
    hard_start_fraction: float = _f(
        0.0,
        "share of step 2 episodes that are new scenes whose polar body starts at least"
        " hard_start_deg from three o'clock (episode seeds redrawn until one does); the other"
        " episodes are drawn as without it (replay_failed_fraction of them replay a failure);"
        " 0 = off",
    )
    hard_start_deg: float = _f(110.0, "hard_start_fraction: the least starting distance [deg]")
    lift_explore_prob: float = _f(
        0.0,
        "step 2's exploration only: after a step that turned the cell, with this probability"
        " move the tip 1 um out along the contact normal (the move that indents least) instead"
        " of acting, so the replay shows whether a shallower press still turns it; 0 = off",
    )
    failed_scenes_kept: int = _f(200, "most recent failed scenes kept for replay_failed_fraction")
    train_frequency: int = _f(1, "env steps between updates in step 2")
    gradient_steps: int = _f(1, "updates each time step 2 trains")
    # --- learning
    force_weight_scale: float = _f(
        1.0,
        "multiplies Eq. 5's force penalty in the training reward only (the agent's and the"
        " demonstrations' transitions); evaluations and the logged returns keep the paper's",
    )
    excess_force_weight_scale: float = _f(
        0.0,
        "charges, in the training reward only, each step's force beyond what turning the cell"
        " needed (F_I - F_I,min of Eq. 3, known to the simulator, not observed) this many times"
        " Eq. 5's force weight, on top of force_weight_scale; 0 = off",
    )
    force_budget_fraction: float = _f(
        0.0,
        "a force budget: > 0 adds to excess_force_weight_scale a multiplier that each greedy"
        " evaluation raises while its mean total force (successful episodes) is above this"
        " fraction of demo_policy's on the same scenes and lowers, down to 0, while it is below"
        " (a Lagrange multiplier); the evaluations then rank networks by success, then by how"
        " far over the budget, then by return; needs eval_interval_episodes > 0; demo_policy"
        " must be the scripted policy that recorded --demos (for a person's or a network's"
        " demonstrations the budget is a fraction of their own mean); 0 = off",
    )
    force_multiplier_lr: float = _f(
        10.0,
        "force_budget_fraction: the multiplier's change per evaluation per unit of relative"
        " overshoot (force / budget - 1)",
    )
    force_multiplier_max: float = _f(200.0, "force_budget_fraction: the multiplier's ceiling")
    exit_penalty: float = _f(
        0.0,
        "extra penalty for leaving the field of view, added to Eq. 5's fail term (-2) in the"
        " training reward only; evaluations and the logged returns keep the paper's",
    )
    gamma: float = _f(0.99, "discount factor (not in the paper; usual DQN value)")
    learning_rate: float = _f(1e-4, "Adam learning rate (not in the paper)")
    target_update_interval: int = _f(1000, "updates between target-network copies")
    huber_delta: float = _f(1.0, "Huber loss threshold")
    max_grad_norm: float = _f(10.0, "gradient clipping: max global L2 norm; 0 = off")
    double_dqn: bool = _f(False, "Double DQN targets (off in the paper)")
    n_step: int = _f(1, "rewards summed before bootstrapping (paper: 1)")
    margin_weight: float = _f(0.0, "weight of the DQfD large-margin loss on demos; 0 = off")
    margin: float = _f(0.8, "margin of the large-margin loss")
    margin_end_fraction: float = _f(
        1.0,
        "margin_weight at the end of step 2's budget, as a fraction (linear decay over step 2;"
        " 1 = off): 0 lets the agent leave its demonstrator's choices behind, the TD loss on"
        " the demonstrations staying",
    )
    advantage_alpha: float = _f(
        0.0,
        "advantage learning: subtract this share of the target network's action gap at s from"
        " the TD target, widening the gaps between actions (Bellemare 2016; 0 = off)",
    )
    ema_tau: float = _f(
        0.0,
        "Polyak averaging: after every update the policy network moves this fraction of the way"
        " to the online one; the average is what greedy evaluations play, best.pt keeps and"
        " model.pt's policy is (0 = off: the online network itself)",
    )
    lr_end_fraction: float = _f(
        1.0, "learning rate at the end of step 2's budget, as a fraction (linear decay; 1 = off)"
    )
    # --- greedy evaluation during step 2 (keeps the best network as best.pt)
    eval_interval_episodes: int = _f(0, "step 2 episodes between greedy evaluations; 0 = off")
    eval_episodes: int = _f(30, "episodes of each greedy evaluation (fixed held-out seeds)")
    ensemble_size: int = _f(
        1,
        "networks whose mean Q-values best.pt acts on at the end of step 2: the final one and"
        " the best-evaluated ones before it (a snapshot ensemble); 1 = the single best network",
    )
    # --- run
    seed: int = _f(0, "seed of the run (network init, sampling, exploration, episodes)")
    torch_threads: int = _f(
        0,
        "CPU threads for torch; 0 = one per physical core this process may use"
        " (OMP_NUM_THREADS if set); runs sharing a CPU should split its cores (1 each for 2"
        " runs on 2 cores)",
    )
    checkpoint_interval: int = _f(10_000, "updates between checkpoints (and at the end)")
    log_interval: int = _f(250, "updates between rows of losses.csv")
    random_level_episodes: int = _f(20, "random-policy episodes for the 'random' level of Fig. 5")
    save_replay: bool = _f(True, "save the replay memory with each checkpoint (exact --resume)")

    def __post_init__(self) -> None:
        def need(ok: bool, name: str, rule: str) -> None:
            if not ok:
                raise ValueError(f"{name} = {getattr(self, name)!r}: {rule}")

        need(self.obs_mode in ("pixels", "state"), "obs_mode", "expected 'pixels' or 'state'")
        need(
            self.network in ("paper", "nature", "small", "mlp"),
            "network",
            "expected paper|nature|small|mlp",
        )
        if self.obs_mode == "state":
            need(self.network == "mlp", "network", "obs_mode = 'state' needs network = 'mlp'")
            need(not self.state_estimator, "state_estimator", "needs obs_mode = 'pixels'")
        elif self.state_estimator:
            need(self.network == "mlp", "network", "state_estimator = true needs network = 'mlp'")
            need(self.stack >= 2, "stack", "state_estimator = true needs at least 2 frames")
            need(
                self.estimator_time_min > 0 or self.estimator_updates > 0,
                "estimator_time_min",
                "set estimator_time_min or estimator_updates",
            )
            need(
                self.time_limit_min <= 0 or self.estimator_time_min < self.time_limit_min,
                "estimator_time_min",
                f"step 0 must leave steps 1 and 2 some of time_limit_min = {self.time_limit_min:g}",
            )
        else:
            need(self.network != "mlp", "network", "obs_mode = 'pixels' needs paper|nature|small")
        need(not self.tip_reader or self.state_estimator, "tip_reader", "needs state_estimator")
        if not self.state_estimator:
            need(
                self.estimator_tune_interval == 0,
                "estimator_tune_interval",
                "needs state_estimator = true",
            )
        if self.obs_mode == "pixels":
            need(not self.stroke_memory, "stroke_memory", "needs obs_mode = 'state'")
        need(len(self.hidden_sizes) > 0 and min(self.hidden_sizes) > 0, "hidden_sizes", "≥ 1 each")
        for name in (
            "stack",
            "max_episode_steps",
            "batch_size",
            "train_frequency",
            "gradient_steps",
            "target_update_interval",
            "n_step",
            "checkpoint_interval",
            "log_interval",
            "ensemble_size",
            "estimator_batch_size",
            "estimator_tune_capacity",
        ):
            need(getattr(self, name) >= 1, name, "must be ≥ 1")
        need(self.estimator_tune_batch_size >= 2, "estimator_tune_batch_size", "must be ≥ 2")
        for name in (
            "torch_threads",
            "demo_episodes",
            "pretrain_updates",
            "train_episodes",
            "train_env_steps",
            "learning_starts",
            "epsilon_anneal_frames",
            "random_level_episodes",
            "eval_interval_episodes",
            "estimator_updates",
            "estimator_tune_interval",
        ):
            need(getattr(self, name) >= 0, name, "must be ≥ 0")
        need(self.failed_scenes_kept >= 1, "failed_scenes_kept", "must be ≥ 1")
        need(self.eval_episodes >= 1, "eval_episodes", "must be ≥ 1")
        need(0.0 < self.lr_end_fraction <= 1.0, "lr_end_fraction", "must be in (0, 1]")
        need(self.buffer_size >= 2, "buffer_size", "must be ≥ 2")
        need(0.0 <= self.hard_start_deg < 180.0, "hard_start_deg", "must be in [0, 180)")
        for name in (
            "epsilon_start",
            "epsilon_end",
            "demo_fraction",
            "gamma",
            "replay_failed_fraction",
            "hard_start_fraction",
            "lift_explore_prob",
            "ema_tau",
            "advantage_alpha",
            "margin_end_fraction",
        ):
            need(0.0 <= getattr(self, name) <= 1.0, name, "must be in [0, 1]")
        for name in ("learning_rate", "huber_delta", "estimator_learning_rate"):
            value = getattr(self, name)
            need(math.isfinite(value) and value > 0, name, "must be > 0")
        for name in (
            "max_grad_norm",
            "margin_weight",
            "margin",
            "time_limit_min",
            "state_delta_scale",
            "force_weight_scale",
            "excess_force_weight_scale",
            "force_budget_fraction",
            "force_multiplier_lr",
            "force_multiplier_max",
            "exit_penalty",
            "estimator_time_min",
            "turn_threshold_deg",
        ):
            value = getattr(self, name)
            need(math.isfinite(value) and value >= 0, name, "must be ≥ 0")
        need(
            self.demo_policy in DEMO_POLICIES,
            "demo_policy",
            "expected expert|probing-expert|noisy-expert",
        )
        need(
            self.train_episodes > 0 or self.train_env_steps > 0 or self.time_limit_min > 0,
            "train_episodes",
            "set at least one of train_episodes, train_env_steps, time_limit_min",
        )

    # ------------------------------------------------------------------ helpers
    @property
    def variant(self) -> str:
        """Name of the prior-knowledge variant: ``dqn``, ``step1``, ``step2`` or ``both``."""
        for name, flags in VARIANTS.items():
            if flags == (self.prior_step1, self.prior_step2):
                return name
        raise AssertionError("unreachable")

    @property
    def uses_demos(self) -> bool:
        """Whether the run needs demonstrations (prior knowledge in either step, or step 0)."""
        return self.prior_step1 or self.prior_step2 or self.state_estimator

    def env_kwargs(self) -> dict[str, Any]:
        """Arguments of :func:`cellsim.make_env` for this configuration (``stack`` included)."""
        return {
            "stack": self.stack,
            "obs_mode": self.obs_mode,
            "randomize": self.randomize,
            "max_episode_steps": self.max_episode_steps,
            **({"stroke_memory": True} if self.stroke_memory else {}),
        }

    def train_env_kwargs(self) -> dict[str, Any]:
        """:meth:`env_kwargs` of the env the agent trains in: the force weight rescaled."""
        kwargs = self.env_kwargs()
        if self.force_weight_scale != 1.0:
            kwargs["reward_weights"] = RewardWeights(
                force_per_n=RewardWeights().force_per_n * self.force_weight_scale
            )
        return kwargs

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (tuples as lists), for checkpoints and JSON."""
        items = dataclasses.asdict(self).items()
        return {k: list(v) if isinstance(v, tuple) else v for k, v in items}

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> TrainConfig:
        """Rebuild a configuration saved by :meth:`to_dict` (unknown keys are an error)."""
        return cls().replace(**values)

    def replace(self, **changes: Any) -> TrainConfig:
        """A copy with some fields changed, values coerced to the fields' types."""
        names = {f.name: f for f in fields(self)}
        coerced = {}
        for key, value in changes.items():
            if key not in names:
                raise ValueError(_unknown(key, names))
            coerced[key] = _coerce(key, getattr(self, key), value)
        return dataclasses.replace(self, **coerced)

    @classmethod
    def describe(cls) -> str:
        """One line per field: name, default (paper preset) and help."""
        base = cls()
        rows = []
        for f in fields(cls):
            value = getattr(base, f.name)
            shown = ",".join(map(str, value)) if isinstance(value, tuple) else value
            rows.append(f"  {f.name} (default {shown}): {f.metadata['help']}")
        return "\n".join(rows)


def _unknown(key: str, names: Sequence[str]) -> str:
    close = difflib.get_close_matches(key, list(names), n=1)
    hint = f" (did you mean {close[0]}?)" if close else ""
    return f"unknown training parameter {key!r}{hint}; see cellsim train --help-params"


def _to_bool(value: Any) -> bool:
    if isinstance(value, str):
        low = value.strip().lower()
        if low in ("1", "true", "yes", "on"):
            return True
        if low in ("0", "false", "no", "off"):
            return False
        raise ValueError
    if isinstance(value, int | float) and value in (0, 1):
        return bool(value)
    raise ValueError


def _to_int(value: Any) -> int:
    if isinstance(value, bool):
        raise ValueError
    number = float(value.replace("_", "")) if isinstance(value, str) else float(value)
    if not number.is_integer():
        raise ValueError
    return int(number)


def _to_float(value: Any) -> float:
    if isinstance(value, bool):
        raise ValueError
    return float(value.replace("_", "") if isinstance(value, str) else value)


def _to_ints(value: Any) -> tuple[int, ...]:
    items = value.split(",") if isinstance(value, str) else list(value)
    return tuple(int(str(v).strip()) for v in items if str(v).strip())


def _to_str(value: Any) -> str:
    if not isinstance(value, str):
        raise ValueError
    return value


_CONVERTERS: tuple[tuple[type, Any], ...] = (
    (bool, _to_bool),  # before int: a bool is an int
    (int, _to_int),
    (float, _to_float),
    (tuple, _to_ints),
    (str, _to_str),
)


def _coerce(key: str, default: Any, value: Any) -> Any:
    """Convert ``value`` (often a string from the command line) to the type of ``default``."""
    convert = next((f for t, f in _CONVERTERS if isinstance(default, t)), None)
    if convert is not None:
        try:
            return convert(value)
        except (TypeError, ValueError):
            pass
    kind = type(default).__name__ if not isinstance(default, tuple) else "comma-separated ints"
    raise ValueError(f"training parameter {key} = {value!r}: expected {kind}")


_FAST_COMMON: dict[str, Any] = {
    "double_dqn": True,
    "n_step": 3,
    "margin_weight": 1.0,
    "learning_rate": 5e-4,
    "train_episodes": 0,
    "random_level_episodes": 20,
    # demonstrations from an operator who, like the agent, cannot see the mechanics: the
    # expert's choices depend on E, μ, P, which no observation shows, and imitate badly
    "demo_policy": "probing-expert",
    # the network of the best greedy evaluation is kept (best.pt); the rate decays to 10%
    "lr_end_fraction": 0.1,
}

_FAST_STATE: dict[str, Any] = {
    **_FAST_COMMON,
    "stack": 4,  # the last 4 state vectors: whether the cell turns is visible
    "network": "mlp",
    "learning_rate": 1e-3,
    "margin_weight": 0.3,
    "n_step": 5,  # credit for the slow rotation reward reaches the press that allowed it
    # a greedy agent stuck in a loop (a refused move, "stay", dithering) loses little
    # per step next to values of ≈ 30: advantage learning widens those action gaps
    # (five seeds: 91.3% mean, 88-94%, against 89.6% without)
    "advantage_alpha": 0.9,
    # the cell's mechanics are not observed, so the depth that turns it must be found
    # by pressing: the stroke memory keeps it (and the deepest press since), which ends
    # the loops of re-pressing too shallow; with it the longer horizon of γ = 0.99 (which
    # lost without it) meets the cell at better heights and sides (five seeds: 97.6%
    # mean against 96.1% with neither, γ = 0.98)
    "stroke_memory": True,
    "gamma": 0.99,
    "pretrain_updates": 3000,
    "learning_starts": 1000,
    # keep exploring "press deeper" while a stroke does not turn the cell
    "epsilon_start": 0.1,
    "epsilon_end": 0.01,
    "epsilon_anneal_frames": 100_000,
    "demo_fraction": 0.2,  # less pull towards the demonstrations' just-past-threshold depth
    # rotations over 120° (a polar body near the holding pipette) fail most: replay
    # failed scenes in 30% of the episodes (with edge_margin: 89.6% mean over 5 seeds in
    # 10 min, against 83.2% over 4 runs without replay)
    "replay_failed_fraction": 0.3,
    # every failure starts > 110° away (a third of the scenes): half of the episodes
    # are new scenes drawn from those (the failures' replay: 30% of the other half)
    "hard_start_fraction": 0.5,
    "demo_episodes": 1000,  # when --demos is omitted: ≈ 1 min of probing-expert play
    # the update, not the env, is the cost: large batches every 8 env steps see 8× more
    # episodes than one small batch per step in the same time (68% → 87% in 10 min)
    "train_frequency": 8,
    "batch_size": 512,
    "eval_interval_episodes": 50,
    "eval_episodes": 50,
    # best.pt acts on the mean Q-values of the final and the two best-evaluated
    # networks: fewer loops (the networks' values err differently), and a final network
    # that declined late in the run is outvoted (five seeds, full evaluations of the
    # same runs: 99.2% mean against 98.2% with the final and the best one only)
    "ensemble_size": 3,
    # Eq. 5's force term is ≈ 1% of a return: 10× in training presses ≈ 40% less
    "force_weight_scale": 10.0,
    # Eq. 5 charges leaving the field of view only its fail term, -2 next to a success
    # worth 20: the agent ran its last stroke out of the field of view 1° short of the
    # target. 20 more in training (-22 in all) makes that rare (five seeds: 98.9% mean
    # against 97.6%, three of them 99.5-99.7%)
    "exit_penalty": 20.0,
    "target_update_interval": 500,
    "buffer_size": 100_000,
    "time_limit_min": 10.0,
    "checkpoint_interval": 5000,
}

PRESETS: dict[str, dict[str, dict[str, Any]]] = {
    "paper": {
        "pixels": {},
        "state": {"stack": 1, "network": "mlp"},
    },
    "fast": {
        "pixels": {
            # the frames are read into state estimates (step 0), and the state preset learns
            # on those: a CNN trained end to end on the reward stopped at 61-64% in an hour (97.1%
            # with this and turn_threshold_deg, one seed)
            **{k: v for k, v in _FAST_STATE.items() if k != "stroke_memory"},
            "state_estimator": True,
            "estimator_time_min": 12.0,
            # the stroke memory's "the cell turned" from the moments, not the classifier:
            # a true-state Q-network on the estimates solves 92% against 76% (BENCHMARKS.md,
            # "Pixel observations, the `fast` preset", "Which of the estimator's readings cost
            # most")
            "turn_threshold_deg": 0.4,
            # near the edges the tip is read from the frame by the pipette's shape: the
            # network alone then nearly keeps the pipette in sight (98.6% with 0%, 99.3% and
            # 98.3% with 0.1% out of sight, seeds 2, 1, 0, against 96.3-97.2% with 1.3-2.2%)
            "tip_reader": True,
            "time_limit_min": 60.0,
            "eval_interval_episodes": 150,
        },
        "state": _FAST_STATE,
    },
}
"""Preset name → observation mode → field overrides of the :class:`TrainConfig` defaults."""


TUNED_UPDATES: dict[tuple[str, str], int] = {("fast", "state"): 58_000}
"""(preset, obs_mode) → network updates its time limit bought on the machine it was tuned on.

The ``fast`` state preset's results in BENCHMARKS.md ("State observations, the `fast` preset")
come from runs of 59,000–68,000 updates in 10 minutes (two torch threads, one per core). One
thread on a CPU half as fast made 27,000–32,000 and lost about 1.5 points of success on average;
20 minutes there gave the tuned results back."""


def budget_hint(
    preset_name: str, obs_mode: str, summary: Mapping[str, Any], time_limit_min: float
) -> str | None:
    """A one-line hint when a time-limited run made far fewer updates than its preset was tuned on.

    Parameters
    ----------
    preset_name, obs_mode : str
        The preset and observation the run was configured from.
    summary : mapping
        The run's ``summary.json`` (``counters["updates"]``, ``stopped_by_time_limit`` and,
        named in the hint, ``torch_threads``).
    time_limit_min : float
        The run's ``time_limit_min``.

    Returns
    -------
    str or None
        The hint, naming the time limit that would buy the tuned number of updates on this
        CPU (and ``torch_threads=0`` if the run used fewer threads than the physical cores it
        may use); None if the preset has no tuned count, the time limit is not the preset's own (one
        chosen on purpose), the run did not stop on it or made at least 80% of the tuned
        updates.
    """
    tuned = TUNED_UPDATES.get((preset_name, obs_mode))
    updates = int(summary.get("counters", {}).get("updates", 0))
    if not tuned or not summary.get("stopped_by_time_limit") or updates <= 0:
        return None
    if float(time_limit_min) != preset(preset_name, obs_mode).time_limit_min:
        return None
    if updates >= 0.8 * tuned:
        return None
    minutes = math.ceil(float(time_limit_min) * tuned / updates)
    threads = summary.get("torch_threads")
    on = f" on {threads} torch thread{'s' if threads != 1 else ''}" if threads else ""
    hint = (
        f"this CPU made {updates:,} updates in {float(time_limit_min):g} min{on}; the"
        f" {preset_name} {obs_mode} preset's results (BENCHMARKS.md) come from ≈{tuned:,}: for"
        f" them, train with --set time_limit_min={minutes}"
    )
    cores = resolve_threads(0)
    if threads and int(threads) < cores:
        hint += f" (or with --set torch_threads=0, which uses all {cores} cores)"
    return hint


SYSFS_CPU = Path("/sys/devices/system/cpu")
"""Where Linux describes each logical CPU's physical core (``cpuN/topology``)."""


def resolve_threads(torch_threads: int) -> int:
    """The number of torch threads a run uses for its ``torch_threads`` setting.

    Parameters
    ----------
    torch_threads : int
        ``TrainConfig.torch_threads``: a count ≥ 1, or 0 for one per physical core.

    Returns
    -------
    int
        ``torch_threads`` itself when ≥ 1. For 0, ``OMP_NUM_THREADS`` when that is set to a
        positive integer (Ray, SLURM and most schedulers set it to a job's share), else the
        physical cores among the CPUs this process may run on (its affinity, which containers
        and ``taskset`` restrict; two hyperthreads of one core count once, as in torch's own
        default, because a second thread on the same core slows the update down), at least 1.
        Where the topology cannot be read (no Linux sysfs), the logical CPUs.
    """
    if int(torch_threads) >= 1:
        return int(torch_threads)
    env = os.environ.get("OMP_NUM_THREADS", "").strip()
    if env.isdigit() and int(env) >= 1:
        return int(env)
    try:
        cpus = sorted(os.sched_getaffinity(0))
    except AttributeError:  # not Linux: the logical CPUs
        return max(1, os.cpu_count() or 1)
    cores = set()
    for cpu in cpus:
        topology = SYSFS_CPU / f"cpu{cpu}" / "topology"
        try:
            package = (topology / "physical_package_id").read_text().strip()
            cores.add((package, (topology / "core_id").read_text().strip()))
        except OSError:  # no sysfs (some containers): count logical CPUs
            return max(1, len(cpus))
    return max(1, len(cores))


def preset(name: str, obs_mode: str = "pixels") -> TrainConfig:
    """The configuration of a preset for an observation mode.

    Parameters
    ----------
    name : {"paper", "fast"}
        Preset.
    obs_mode : {"pixels", "state"}, default "pixels"
        Observation; with ``state`` the network is an MLP on the unstacked state vector.

    Returns
    -------
    TrainConfig
        The preset's configuration.
    """
    if name not in PRESETS:
        raise ValueError(f"preset = {name!r}: expected one of {', '.join(PRESETS)}")
    if obs_mode not in PRESETS[name]:
        raise ValueError(f"obs_mode = {obs_mode!r}: expected 'pixels' or 'state'")
    return TrainConfig().replace(obs_mode=obs_mode, **PRESETS[name][obs_mode])


def load_toml(path: str | Path) -> dict[str, Any]:
    """Read training parameters from a TOML file (a flat table, or a ``[train]`` table).

    Raises
    ------
    CellsimError
        If the file is missing or not valid TOML (one line).
    """
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise CellsimError(f"config file not found: {p}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise CellsimError(f"config file {p} is not valid TOML: {exc}") from None
    table = data.get("train", data)
    if not isinstance(table, dict):
        raise CellsimError(f"config file {p}: [train] must be a table")
    return dict(table)


def parse_overrides(items: Sequence[str]) -> dict[str, str]:
    """Parse ``key=value`` strings from ``--set``."""
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"--set {item!r}: expected key=value")
        out[key.strip()] = value.strip()
    return out


def build_config(
    preset_name: str = "paper",
    obs_mode: str = "pixels",
    toml_path: str | Path | None = None,
    overrides: Mapping[str, Any] | None = None,
) -> TrainConfig:
    """Preset, then TOML, then explicit overrides (later ones win).

    Parameters
    ----------
    preset_name : str, default "paper"
        ``paper`` or ``fast``.
    obs_mode : str, default "pixels"
        Observation mode selecting the preset's variant.
    toml_path : path, optional
        TOML file of field values.
    overrides : mapping, optional
        Field values (strings are coerced).

    Returns
    -------
    TrainConfig
        The validated configuration.
    """
    cfg = preset(preset_name, obs_mode)
    if toml_path is not None:
        cfg = cfg.replace(**load_toml(toml_path))
    if overrides:
        cfg = cfg.replace(**dict(overrides))
    return cfg
