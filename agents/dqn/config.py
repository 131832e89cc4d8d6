"""Training configuration of the DQN agent: one frozen dataclass, three recipes, TOML and ``--set``.

:class:`TrainConfig` holds every hyperparameter of the two-step training; each field declares its
help text and bounds (``TrainConfig.describe()``, printed by ``cellsim train --help-params``).
Budgets are counts (updates, env steps, episodes), never time. Recipes (:data:`PRESETS`):

* ``paper``: the paper's settings (Section III) — 4×80×80 pixels, the Fig. 4 network, step 1 =
  1,000,000 updates on the demonstrations, step 2 = 9,000 episodes with 5,000 observation frames,
  ε 0.2 → 0.0001 over 200,000 frames, replay 50,000, batch 64 with 40% demonstrations. The paper
  does not give the learning rate, discount or target-update period; the values here are the
  usual DQN ones and are marked as assumptions.
* ``fast``: settings tuned to reach the success goals with few updates on a CPU (n-step returns,
  Double DQN, the DQfD margin loss, 3,000 step-1 updates, one update of 512 every 8 env steps
  for 440,000 env steps, demonstrations from the probing expert, a decaying learning rate and
  the best greedy networks kept as ``best.pt``; for state observations also 1,000 demonstration
  episodes, hard starts and replayed failures, advantage-learning targets and the env's stroke
  memory). For pixel observations ``fast`` first fits a state estimator to the demonstrations'
  frames (step 0, 10,000 updates) and then trains as the state recipe does on its estimates.
* ``gentle``: the ``fast`` state recipe learning from the noisy expert, asked to press less than
  it (a charge on the force beyond each turn's threshold and a force budget), three times as long.

A configuration is built as recipe → TOML file → ``--set key=value`` overrides
(:func:`build_config`).
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import os
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from cellsim.errors import CellsimError

__all__ = [
    "DEMO_POLICIES",
    "PRESETS",
    "VARIANTS",
    "TrainConfig",
    "build_config",
    "load_toml",
    "parse_overrides",
    "preset",
    "resolve_threads",
]


def _f(
    default: Any,
    help: str,
    *,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    choices: tuple[str, ...] | None = None,
) -> Any:
    """A config field with its help text and bounds (lo ≤ value ≤ hi, or one of choices)."""
    if isinstance(default, list | dict):
        raise TypeError("mutable default")
    bounds = {"lo": lo, "hi": hi, "lo_open": lo_open, "choices": choices}
    return field(default=default, metadata={"help": help, **bounds})


def _out_of_bounds(value: Any, meta: Mapping[str, Any]) -> str | None:
    """What is wrong with a field's value by its declared bounds, or None."""
    if meta.get("choices") is not None:
        choices = meta["choices"]
        return None if value in choices else f"expected one of {'|'.join(choices)}"
    lo, hi = meta.get("lo"), meta.get("hi")
    if lo is None and hi is None:
        return None
    values = value if isinstance(value, tuple) else (value,)
    if isinstance(value, tuple) and not value:
        return "needs at least one value"
    for v in values:
        too_low = lo is not None and (v <= lo if meta.get("lo_open") else v < lo)
        too_high = hi is not None and v > hi
        if too_low or too_high or (isinstance(v, float) and not math.isfinite(v)):
            return _bounds_text(lo, hi, bool(meta.get("lo_open")))
    return None


def _bounds_text(lo: float | None, hi: float | None, lo_open: bool) -> str:
    if hi is None:
        return f"must be {'>' if lo_open else '≥'} {lo:g}"
    return f"must be in {'(' if lo_open else '['}{lo:g}, {hi:g}]"


_EXPERIMENT = "an experiment that did not pay: docs/experiments.md"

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
    """Every hyperparameter of the two-step DQN training (defaults: the ``paper`` recipe).

    Each field declares its help text and bounds (``metadata``: ``help``, ``lo``, ``hi``,
    ``choices``); :meth:`__post_init__` checks them all the same way, then the few rules that
    tie two fields together (:data:`_RULES`). :meth:`describe` lists the fields.
    """

    # --- observation and network
    obs_mode: str = _f("pixels", "observation: 'pixels' (stacked 80×80 frames) or 'state'",
                       choices=("pixels", "state"))  # fmt: skip
    stack: int = _f(4, "frames stacked per observation (paper: 4)", lo=1)
    network: str = _f(
        "paper",
        "Q-network: 'paper' (Fig. 4), 'nature' (Nature DQN), 'small' (2013 DQN) or 'mlp'",
        choices=("paper", "nature", "small", "mlp"),
    )
    hidden_sizes: tuple[int, ...] = _f((256, 256), "hidden widths of the 'mlp' network", lo=1)
    species: str = _f(
        "porcine",
        "species preset of the cells (cellsim/presets/NAME.toml, or a TOML path): their"
        " nominal mechanics and the ranges drawn at every reset",
    )
    state_estimator: bool = _f(
        False,
        "pixels: before step 1 (step 0), fit a CNN to read the state vector from each stack of"
        " frames, supervised by the demonstrations' states; the Q-network ('mlp') then acts on"
        " the last `stack` estimates with a stroke memory kept from them"
        " (agents.dqn.estimator). The frames stay all the agent sees",
    )
    estimator_updates: int = _f(10_000, "state_estimator: step 0 updates (batches of 128)", lo=1)
    turn_threshold_deg: float = _f(
        0.4,
        "state_estimator: the stroke memory takes a move to have turned the cell when the"
        " polar body's direction about the cell's centre, read from the last two frames'"
        " moments, changed by more than this [deg]; 0 = the estimator's learned classifier"
        " (which misreads far more turns)",
        lo=0.0,
    )
    tip_reader: bool = _f(
        False,
        "state_estimator: within 12 µm of the field of view's edges, the tip's position and"
        " edge_margin are read from the newest frame by matching the injection pipette's known"
        " shape (agents.dqn.tip_reader, within about 0.5 µm) instead of the estimator's",
    )
    # --- environment
    randomize: bool = _f(True, "draw the cell mechanics from the species' ranges at every reset")
    max_episode_steps: int = _f(500, "step limit of an episode (truncation, paper: 500)", lo=1)
    stroke_memory: bool = _f(
        False,
        "state observations: append the env's stroke memory (the depth that last turned the "
        "cell, its contact normal, the deepest press since)",
    )
    # --- prior knowledge
    prior_step1: bool = _f(True, "step 1: pretrain on the demonstrations alone")
    prior_step2: bool = _f(True, "step 2: keep a share of demonstrations in every batch")
    demo_episodes: int = _f(
        200, "episodes recorded with demo_policy when --demos is not given", lo=0
    )
    demo_policy: str = _f(
        "expert",
        "policy recording the demonstrations: expert, probing-expert or noisy-expert",
        choices=DEMO_POLICIES,
    )
    # --- budget: step 1 in updates, step 2 in episodes or env steps (the first reached ends it)
    pretrain_updates: int = _f(1_000_000, "step 1 updates on the demonstrations (paper: 1e6)",
                               lo=0)  # fmt: skip
    train_episodes: int = _f(9000, "step 2 episodes (paper: 9000); 0 = no limit", lo=0)
    train_env_steps: int = _f(0, "step 2 env steps; 0 = no limit", lo=0)
    # --- step 2 exploration and replay
    learning_starts: int = _f(5000, "observation frames before step 2 updates (paper: 5000)", lo=0)
    epsilon_start: float = _f(0.2, "ε during observation and at the start of annealing (0.2)",
                              lo=0.0, hi=1.0)  # fmt: skip
    epsilon_end: float = _f(0.0001, "ε after annealing (paper: 0.0001)", lo=0.0, hi=1.0)
    epsilon_anneal_frames: int = _f(200_000, "frames over which ε falls (paper: 200000)", lo=0)
    buffer_size: int = _f(50_000, "replay memory size in frames ≈ transitions (paper: 50000)",
                          lo=2)  # fmt: skip
    batch_size: int = _f(64, "transitions per update (paper: 64)", lo=1)
    demo_fraction: float = _f(0.4, "share of demonstrations per step 2 batch (paper: 0.4)",
                              lo=0.0, hi=1.0)  # fmt: skip
    replay_failed_fraction: float = _f(
        0.0,
        "share of step 2 episodes that replay the scene of a failed training episode not yet"
        " solved (same seed: cell, mechanics, start); 0 = off, every episode new (the paper)",
        lo=0.0,
        hi=1.0,
    )
    hard_start_fraction: float = _f(
        0.0,
        "share of step 2 episodes that are new scenes whose polar body starts at least 110°"
        " from three o'clock (episode seeds redrawn until one does); the other episodes are"
        " drawn as without it (replay_failed_fraction of them replay a failure); 0 = off",
        lo=0.0,
        hi=1.0,
    )
    train_frequency: int = _f(1, "env steps between updates in step 2", lo=1)
    # --- the training reward (evaluations and the logged returns keep Eq. 5 as published)
    force_weight_scale: float = _f(
        1.0, "multiplies Eq. 5's force penalty in the training reward", lo=0.0
    )
    excess_force_weight_scale: float = _f(
        0.0,
        "charges in the training reward each step's force beyond what turning the cell"
        " needed (F_I - F_I,min of Eq. 3, known to the simulator, not observed) this many times"
        " Eq. 5's force weight, on top of force_weight_scale; 0 = off",
        lo=0.0,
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
        lo=0.0,
    )
    exit_penalty: float = _f(
        0.0,
        "extra penalty for leaving the field of view, added to Eq. 5's fail term (-2) in the"
        " training reward",
        lo=0.0,
    )
    # --- learning
    gamma: float = _f(0.99, "discount factor (not in the paper; usual DQN value)", lo=0.0, hi=1.0)
    learning_rate: float = _f(1e-4, "Adam learning rate (not in the paper)", lo=0.0, lo_open=True)
    target_update_interval: int = _f(1000, "updates between target-network copies", lo=1)
    max_grad_norm: float = _f(10.0, "gradient clipping: max global L2 norm; 0 = off", lo=0.0)
    double_dqn: bool = _f(False, "Double DQN targets (off in the paper)")
    n_step: int = _f(1, "rewards summed before bootstrapping (paper: 1)", lo=1)
    margin_weight: float = _f(
        0.0, "weight of the DQfD large-margin loss (margin 0.8) on demos; 0 = off", lo=0.0
    )
    advantage_alpha: float = _f(
        0.0,
        "advantage learning: subtract this share of the target network's action gap at s from"
        " the TD target, widening the gaps between actions (Bellemare 2016; 0 = off)",
        lo=0.0,
        hi=1.0,
    )
    lr_end_fraction: float = _f(
        1.0,
        "learning rate at the end of step 2's budget, as a fraction (linear decay; 1 = off)",
        lo=0.0,
        hi=1.0,
        lo_open=True,
    )
    # --- greedy evaluation during step 2 (keeps the best network as best.pt)
    eval_interval_episodes: int = _f(0, "step 2 episodes between greedy evaluations; 0 = off",
                                     lo=0)  # fmt: skip
    eval_episodes: int = _f(30, "episodes of each greedy evaluation (fixed held-out seeds)", lo=1)
    ensemble_size: int = _f(
        1,
        "networks whose mean Q-values best.pt acts on at the end of step 2: the final one and"
        " the best-evaluated ones before it (a snapshot ensemble); 1 = the single best network",
        lo=1,
    )
    # --- run
    seed: int = _f(0, "seed of the run (network init, sampling, exploration, episodes)")
    torch_threads: int = _f(
        1,
        "CPU threads for torch; 0 = one per physical core this process may use"
        " (OMP_NUM_THREADS if set). One is the default: the results do not depend on the"
        " machine's core count, and a shared machine does not slow the update down",
        lo=0,
    )
    checkpoint_interval: int = _f(10_000, "updates between checkpoints (and at the end)", lo=1)
    log_interval: int = _f(250, "updates between rows of losses.csv", lo=1)

    def __post_init__(self) -> None:
        for f in fields(self):
            problem = _out_of_bounds(getattr(self, f.name), f.metadata)
            if problem:
                raise ValueError(f"{f.name} = {getattr(self, f.name)!r}: {problem}")
        for applies, name, rule in _RULES:
            if applies(self):
                raise ValueError(f"{name} = {getattr(self, name)!r}: {rule}")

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
        """Arguments of :func:`cellsim.make_env` for this configuration (``stack`` included).

        The env is the paper's, with Eq. 5 as published: the training reward's changes are
        :class:`agents.dqn.reward.TrainingReward`'s.
        """
        return {
            "stack": self.stack,
            "obs_mode": self.obs_mode,
            "randomize": self.randomize,
            "max_episode_steps": self.max_episode_steps,
            **({"stroke_memory": True} if self.stroke_memory else {}),
            **({"preset": self.species} if self.species != "porcine" else {}),
        }

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (tuples as lists), for checkpoints and JSON."""
        items = dataclasses.asdict(self).items()
        return {k: list(v) if isinstance(v, tuple) else v for k, v in items}

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> TrainConfig:
        """Rebuild a configuration saved by :meth:`to_dict`.

        A parameter of an earlier version that this one removed is dropped where it held the
        value that behaves as this version does, and refused (one line naming it) otherwise;
        any other unknown key is an error.
        """
        kept = {}
        for key, value in values.items():
            if key in REMOVED_FIELDS:
                if REMOVED_FIELDS[key][0] is not ANY_VALUE and value != REMOVED_FIELDS[key][0]:
                    raise ValueError(_removed(key, value))
                continue
            kept[key] = value
        return cls().replace(**kept)

    def replace(self, **changes: Any) -> TrainConfig:
        """A copy with some fields changed, values coerced to the fields' types."""
        names = {f.name: f for f in fields(self)}
        coerced = {}
        for key, value in changes.items():
            if key in REMOVED_FIELDS:
                raise ValueError(_removed(key))
            if key not in names:
                raise ValueError(_unknown(key, names))
            coerced[key] = _coerce(key, getattr(self, key), value)
        return dataclasses.replace(self, **coerced)

    @classmethod
    def describe(cls, base: TrainConfig | None = None) -> str:
        """One line per field: name, value in ``base`` (default: the paper recipe's) and help."""
        base = cls() if base is None else base
        rows = []
        for f in fields(cls):
            value = getattr(base, f.name)
            shown = ",".join(map(str, value)) if isinstance(value, tuple) else value
            rows.append(f"  {f.name} ({shown}): {f.metadata['help']}")
        return "\n".join(rows)


_RULES: tuple[tuple[Callable[[TrainConfig], bool], str, str], ...] = (
    (lambda c: c.obs_mode == "state" and c.network != "mlp", "network",
     "obs_mode = 'state' needs network = 'mlp'"),
    (lambda c: c.obs_mode == "state" and c.state_estimator, "state_estimator",
     "needs obs_mode = 'pixels'"),
    (lambda c: c.state_estimator and c.network != "mlp", "network",
     "state_estimator = true needs network = 'mlp'"),
    (lambda c: c.state_estimator and c.stack < 2, "stack",
     "state_estimator = true needs at least 2 frames"),
    (lambda c: c.obs_mode == "pixels" and not c.state_estimator and c.network == "mlp",
     "network", "obs_mode = 'pixels' needs paper|nature|small"),
    (lambda c: c.tip_reader and not c.state_estimator, "tip_reader", "needs state_estimator"),
    (lambda c: c.obs_mode == "pixels" and c.stroke_memory, "stroke_memory",
     "needs obs_mode = 'state'"),
    (lambda c: c.train_episodes == 0 and c.train_env_steps == 0, "train_episodes",
     "step 2 needs a budget: set train_episodes or train_env_steps"),
    (lambda c: c.force_budget_fraction > 0 and c.eval_interval_episodes == 0,
     "force_budget_fraction",
     "needs greedy evaluations (their force steps the multiplier): set eval_interval_episodes > 0"),
)  # fmt: skip
"""Rules that tie fields together: (is broken, field named in the error, the rule)."""

ANY_VALUE = object()
"""Marks a removed parameter whose every value behaves as this version does."""

REMOVED_FIELDS: dict[str, tuple[Any, str]] = {
    "time_limit_min": (0.0, "budgets are in updates and env steps; cap the wall clock with"
                            " cellsim train --minutes"),
    "estimator_time_min": (0.0, "step 0's budget is estimator_updates"),
    "estimator_batch_size": (128, "step 0 uses batches of 128"),
    "estimator_learning_rate": (1e-3, "step 0's rate is 1e-3, falling to a tenth"),
    "hard_start_deg": (110.0, "hard starts are at least 110° from three o'clock"),
    "failed_scenes_kept": (200, "the 200 most recent failed scenes are kept"),
    "force_multiplier_lr": (10.0, "the force budget's multiplier steps by 10"),
    "force_multiplier_max": (200.0, "the force budget's multiplier stops at 200"),
    "huber_delta": (1.0, "the Huber loss's threshold is 1"),
    "margin": (0.8, "the large margin is 0.8"),
    "gradient_steps": (1, "step 2 makes one update every train_frequency env steps"),
    "save_replay": (True, "the replay memory is saved with every checkpoint"),
    "state_delta_scale": (0.0, _EXPERIMENT),
    "dueling": (False, _EXPERIMENT),
    "ema_tau": (0.0, _EXPERIMENT),
    "estimator_tune_interval": (0, _EXPERIMENT),
    "estimator_tune_batch_size": (64, _EXPERIMENT),
    "estimator_tune_capacity": (20_000, _EXPERIMENT),
    "lift_explore_prob": (0.0, _EXPERIMENT),
    "margin_end_fraction": (1.0, _EXPERIMENT),
    "random_level_episodes": (ANY_VALUE, "the random level of Fig. 5 is measured on"
                                         " eval_episodes episodes; it never changed the weights"),
}  # fmt: skip
"""Parameters of earlier versions: name → (the value that behaves as this version does, or
:data:`ANY_VALUE` for one that did not change what is trained; why)."""


def _removed(key: str, value: Any = None) -> str:
    why = REMOVED_FIELDS[key][1]
    shown = "" if value is None else f" = {value!r}"
    return f"training parameter {key}{shown} was removed ({why})"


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
    # ≈ 58,000 updates (3,000 in step 1, one every 8 of 439,000 env steps): what the preset's
    # results were tuned and measured with (BENCHMARKS.md, "State observations")
    "train_env_steps": 440_000,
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
            # on those: a CNN trained end to end on the reward stopped at 61-64%
            **{k: v for k, v in _FAST_STATE.items() if k != "stroke_memory"},
            "state_estimator": True,
            "estimator_updates": 10_000,
            # near the edges the tip is read from the frame by the pipette's shape: the
            # network alone then nearly keeps the pipette in sight
            "tip_reader": True,
            "eval_interval_episodes": 150,
        },
        "state": _FAST_STATE,
    },
    # the fast state recipe learning from a person's stand-in and asked to press less than it:
    # a training charge on the force beyond each turn's threshold and a force budget of 0.9×
    # the demonstrator's (docs/training.md, "Pressing less than the demonstrator")
    "gentle": {
        "state": {
            **_FAST_STATE,
            "demo_policy": "noisy-expert",
            "excess_force_weight_scale": 20.0,
            "force_budget_fraction": 0.9,
            "train_env_steps": 1_320_000,
        },
    },
}
"""Recipe name → observation mode → field overrides of the :class:`TrainConfig` defaults."""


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
    name : {"paper", "fast", "gentle"}
        Recipe.
    obs_mode : {"pixels", "state"}, default "pixels"
        Observation; with ``state`` the network is an MLP on the unstacked state vector.

    Returns
    -------
    TrainConfig
        The preset's configuration.
    """
    if name not in PRESETS:
        raise ValueError(f"recipe = {name!r}: expected one of {', '.join(PRESETS)}")
    if obs_mode not in PRESETS[name]:
        modes = " or ".join(repr(m) for m in PRESETS[name])
        raise ValueError(f"obs_mode = {obs_mode!r}: recipe {name!r} has {modes}")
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
        The recipe: ``paper``, ``fast`` or ``gentle``.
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
