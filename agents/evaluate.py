"""Honest scoring of any policy: seeded episodes, the paper's metrics, a Wilson interval.

Every episode's seed derives from one evaluation seed (:func:`episode_seeds`), and a policy's own
randomness from the episode seed (:func:`policy_rng`), so two evaluations with the same seed agree
exactly, whatever the number of worker processes. The metrics are those of the paper's Fig. 6:
success rate, out-of-sight rate, return, steps, and the total force and total indentation summed
over the steps of an episode (averaged over successful episodes only, as in the paper).
"""

from __future__ import annotations

import math
import multiprocessing
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from agents.policies import Policy, make_policy

__all__ = [
    "SUMMARY_KEYS",
    "VISION_SUMMARY_KEYS",
    "EpisodeMetrics",
    "EvalReport",
    "episode_seeds",
    "evaluate",
    "hard_episode_seeds",
    "make_policy_env",
    "policy_env",
    "policy_rng",
    "run_episode",
    "summarize",
    "wilson_interval",
]

SUMMARY_KEYS: tuple[str, ...] = (
    "success_rate",
    "success_ci95",
    "out_of_sight_rate",
    "mean_return",
    "mean_steps",
    "mean_total_force_n",
    "mean_total_indentation_um",
    "episodes",
)
"""Keys of :meth:`EvalReport.summary` (the keys of ``cellsim evaluate --json``)."""

VISION_SUMMARY_KEYS: tuple[str, ...] = (
    "vision_failure_rate",
    "mean_tip_error_um",
    "mean_polar_error_deg",
)
"""Keys :meth:`EvalReport.summary` adds when the episodes were observed through a vision
wrapper (``info["vision"]``, e.g. :class:`calibration.loop.MicrographObservation`)."""

VISION_FIELDS: tuple[str, ...] = (
    "vision_frames",
    "vision_lost_frames",
    "mean_tip_error_um",
    "mean_polar_error_deg",
)
"""Fields of :class:`EpisodeMetrics` that only a vision-observed episode fills."""

EnvWrapper = Callable[[Any], Any]
"""``env_wrapper(env) -> env``: changes what a policy observes (picklable for ``workers > 1``)."""

POLICY_STREAM = 0x5EED
"""Second word of the seed sequence of a policy's generator (keeps it apart from the env's)."""


@dataclass(frozen=True)
class EpisodeMetrics:
    """Outcome of one episode.

    Attributes
    ----------
    seed : int
        The episode's seed (``env.reset(seed=...)``).
    success : bool
        The polar body reached three o'clock (within 5°).
    out_of_sight : bool
        The pipette tip left the field of view.
    ret : float
        Sum of the rewards (Eq. 5).
    steps : int
        Steps taken.
    total_force_n : float
        Sum over the steps of F_I (``info["force_n"]``) [N].
    total_indentation_um : float
        Sum over the steps of the indentation (``info["indentation_um"]``) [µm].
    vision_frames, vision_lost_frames : int or None
        With a vision wrapper (``info["vision"]``): frames observed (reset included) and those
        in which a structure was not found; None otherwise.
    mean_tip_error_um, mean_polar_error_deg : float or None
        With a vision wrapper: mean error of the perceived tip [µm] and polar angle [deg]
        against the simulator's over the episode's frames; None otherwise.
    """

    seed: int
    success: bool
    out_of_sight: bool
    ret: float
    steps: int
    total_force_n: float
    total_indentation_um: float
    vision_frames: int | None = None
    vision_lost_frames: int | None = None
    mean_tip_error_um: float | None = None
    mean_polar_error_deg: float | None = None


def episode_seeds(seed: int, n: int) -> list[int]:
    """The seeds of an evaluation's episodes, each from ``SeedSequence([seed, i])``.

    Parameters
    ----------
    seed : int
        Evaluation seed (≥ 0).
    n : int
        Number of episodes.

    Returns
    -------
    list of int
        ``n`` seeds in [0, 2⁶³); episode i's seed does not depend on ``n``.
    """
    seed, n = _check_int("seed", seed, 0), _check_int("episodes", n, 0)
    return [_episode_seed(seed, i) for i in range(n)]


def _episode_seed(seed: int, i: int) -> int:
    return int(np.random.SeedSequence([seed, i]).generate_state(1, np.uint64)[0] >> np.uint64(1))


def hard_episode_seeds(
    seed: int,
    n: int,
    min_start_deg: float,
    env_kwargs: Mapping[str, Any] | None = None,
    max_scanned: int | None = None,
) -> list[int]:
    """The first ``n`` of :func:`episode_seeds` ``(seed, ·)`` whose scene starts far from target.

    Every failure of the trained agents starts with the polar body far from three o'clock (more
    than 110° for the ``fast`` preset's networks): an evaluation on those scenes alone measures
    the same failures with fewer episodes. The seed sequence is scanned in order and each
    candidate scene is reset (not played) to read its starting polar angle, so the result is
    the subsequence of an ordinary evaluation's episodes that start at least ``min_start_deg``
    away: ``hard_episode_seeds(1, k, 110)`` with k the number of such scenes among
    ``episode_seeds(1, 1000)`` are exactly those scenes.

    Parameters
    ----------
    seed : int
        Evaluation seed (≥ 0).
    n : int
        Number of seeds wanted.
    min_start_deg : float
        Least angle between the starting polar body direction and three o'clock [deg], in
        [0, 180).
    env_kwargs : mapping, optional
        Arguments of :class:`cellsim.env.CellRotationEnv` (the parameter ranges decide the
        scenes).
    max_scanned : int, optional
        Give up after this many candidates (default ``100 × n + 1000``).

    Returns
    -------
    list of int

    Raises
    ------
    ValueError
        If ``min_start_deg`` is outside [0, 180) or too few scenes start that far.
    """
    import cellsim

    seed, n = _check_int("seed", seed, 0), _check_int("episodes", n, 0)
    try:
        ok = 0.0 <= float(min_start_deg) < 180.0  # False for NaN
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ValueError(f"min_start_deg = {min_start_deg!r} must be in [0, 180)")
    limit = 100 * n + 1000 if max_scanned is None else int(max_scanned)
    kwargs = {k: v for k, v in dict(env_kwargs or {}).items() if k not in ("obs_mode", "stack")}
    env = cellsim.make_env(obs_mode="state", **kwargs)
    chosen: list[int] = []
    try:
        i = 0
        while len(chosen) < n:
            if i >= limit:
                raise ValueError(
                    f"only {len(chosen)} of {limit} scenes start at least {min_start_deg}° from"
                    f" three o'clock; {n} were asked for"
                )
            s = _episode_seed(seed, i)
            _, info = env.reset(seed=s)
            if abs(info["polar_angle_deg"]) >= min_start_deg:
                chosen.append(s)
            i += 1
    finally:
        env.close()
    return chosen


def policy_rng(seed: int) -> np.random.Generator:
    """The generator a policy gets for the episode of seed ``seed`` (independent of the env's)."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), POLICY_STREAM]))


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval of a success rate (95 % for z = 1.96).

    Parameters
    ----------
    successes : int
        Successful episodes.
    n : int
        Episodes (≥ 1).
    z : float, default 1.96
        Normal quantile.

    Returns
    -------
    tuple of float
        (low, high), within [0, 1].
    """
    if n < 1 or not 0 <= successes <= n:
        raise ValueError(f"wilson_interval: need 0 ≤ successes ≤ n and n ≥ 1, got {successes}/{n}")
    p = successes / n
    z2 = z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z / (1 + z2 / n) * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    return (max(0.0, centre - half), min(1.0, centre + half))


@dataclass(frozen=True)
class EvalReport:
    """The episodes of an evaluation and their summary.

    Attributes
    ----------
    episodes : list of EpisodeMetrics
        One entry per episode, in seed order.
    policy : str
        Name of the evaluated policy.
    seed : int
        Evaluation seed.
    """

    episodes: list[EpisodeMetrics]
    policy: str = ""
    seed: int = 0

    def summary(self) -> dict[str, Any]:
        """The evaluation metrics (``cellsim evaluate --json``), keys :data:`SUMMARY_KEYS`.

        ``mean_total_force_n`` and ``mean_total_indentation_um`` are over successful episodes
        only (None when none succeeded); the other means are over all episodes. Episodes
        observed through a vision wrapper add :data:`VISION_SUMMARY_KEYS`: the fraction of
        frames in which a structure was not found and the frame-weighted mean errors.
        """
        eps = self.episodes
        n = len(eps)
        if n == 0:
            raise ValueError("EvalReport has no episodes")
        wins = [e for e in eps if e.success]
        lo, hi = wilson_interval(len(wins), n)
        return {
            "success_rate": len(wins) / n,
            "success_ci95": [lo, hi],
            "out_of_sight_rate": sum(e.out_of_sight for e in eps) / n,
            "mean_return": math.fsum(e.ret for e in eps) / n,
            "mean_steps": sum(e.steps for e in eps) / n,
            "mean_total_force_n": (
                math.fsum(e.total_force_n for e in wins) / len(wins) if wins else None
            ),
            "mean_total_indentation_um": (
                math.fsum(e.total_indentation_um for e in wins) / len(wins) if wins else None
            ),
            "episodes": n,
            **_vision_summary(eps),
        }

    def rows(self) -> list[dict[str, Any]]:
        """One dict per episode (the :class:`EpisodeMetrics` fields), e.g. for a CSV file.

        The :data:`VISION_FIELDS` columns are left out unless the episodes were observed
        through a vision wrapper.
        """
        keep = any(e.vision_frames is not None for e in self.episodes)
        return [
            {k: v for k, v in asdict(e).items() if keep or k not in VISION_FIELDS}
            for e in self.episodes
        ]


def _vision_summary(eps: Sequence[EpisodeMetrics]) -> dict[str, float]:
    """The :data:`VISION_SUMMARY_KEYS` of the vision-observed episodes ({} if there are none)."""
    seen = [e for e in eps if e.vision_frames]
    if not seen:
        return {}
    frames = sum(e.vision_frames for e in seen)
    return {
        "vision_failure_rate": sum(e.vision_lost_frames for e in seen) / frames,
        "mean_tip_error_um": math.fsum(e.mean_tip_error_um * e.vision_frames for e in seen)
        / frames,
        "mean_polar_error_deg": math.fsum(e.mean_polar_error_deg * e.vision_frames for e in seen)
        / frames,
    }


def make_policy_env(
    policy: Policy,
    obs_mode: str | None = None,
    env_wrapper: EnvWrapper | None = None,
    **env_kwargs: Any,
) -> Any:
    """The env a policy needs: ``cellsim.make_env(stack=policy.stack, obs_mode=...)``.

    Parameters
    ----------
    policy : Policy
        Supplies ``stack``, the default ``obs_mode`` and, if it has them, ``env_options``.
    obs_mode : str, optional
        Override of the observation (only for policies that ignore it, such as the expert).
    env_wrapper : callable, optional
        Applied to the made env (e.g. :class:`calibration.loop.MicrographWrapper`, vision in
        the loop).
    **env_kwargs
        Further arguments of :class:`cellsim.env.CellRotationEnv`.
    """
    import cellsim

    if "obs_mode" in env_kwargs or "stack" in env_kwargs:
        raise ValueError("env_kwargs must not set obs_mode or stack: the policy decides them")
    env = cellsim.make_env(
        stack=policy.stack,
        obs_mode=obs_mode or policy.obs_mode,
        **{**getattr(policy, "env_options", {}), **dict(env_kwargs)},
    )
    return env if env_wrapper is None else env_wrapper(env)


def policy_env(env: Any) -> Any:
    """What ``policy.act`` gets as its env: a wrapper's ``policy_view``, else ``env.unwrapped``.

    A wrapper that changes what the agent perceives (vision in the loop) exposes a
    ``policy_view``, an env-like object whose ``world`` is the perceived one, so that scripted
    policies, which read the world rather than the observation, see only what it sees too.
    """
    try:
        return env.get_wrapper_attr("policy_view")
    except AttributeError:
        return env.unwrapped


def run_episode(policy: Policy, env: Any, seed: int) -> EpisodeMetrics:
    """Play one episode of ``policy`` in ``env`` from ``env.reset(seed=seed)``.

    Parameters
    ----------
    policy : Policy
        Reset with :func:`policy_rng` of the seed, then asked for every action.
    env : gymnasium.Env
        The (possibly wrapped) cell-rotation env; ``policy.act`` gets :func:`policy_env`
        ``(env)`` (``env.unwrapped`` unless a wrapper gives a ``policy_view``).
    seed : int
        Episode seed.

    Returns
    -------
    EpisodeMetrics
    """
    obs, info = env.reset(seed=int(seed))
    policy.reset(policy_rng(seed))
    base = policy_env(env)
    ret = force = indentation = 0.0
    steps = 0
    while True:
        obs, reward, terminated, truncated, info = env.step(policy.act(obs, base))
        ret += float(reward)
        force += info["force_n"]
        indentation += info["indentation_um"]
        steps += 1
        if terminated or truncated:
            break
    vision = info.get("vision") or {}
    return EpisodeMetrics(
        seed=int(seed),
        success=bool(info["is_success"]),
        out_of_sight=bool(info["out_of_sight"]),
        ret=ret,
        steps=steps,
        total_force_n=force,
        total_indentation_um=indentation,
        vision_frames=vision.get("frames"),
        vision_lost_frames=vision.get("lost_frames"),
        mean_tip_error_um=vision.get("mean_tip_error_um"),
        mean_polar_error_deg=vision.get("mean_polar_error_deg"),
    )


def _run_seeds(
    policy: str | Policy,
    policy_options: Mapping[str, Any],
    obs_mode: str | None,
    env_kwargs: Mapping[str, Any],
    seeds: Sequence[int],
    env_wrapper: EnvWrapper | None = None,
) -> list[EpisodeMetrics]:
    """Run episodes in this process (the worker function of :func:`evaluate`)."""
    pol = make_policy(policy, **policy_options) if isinstance(policy, str) else policy
    env = make_policy_env(pol, obs_mode, env_wrapper, **env_kwargs)
    try:
        return [run_episode(pol, env, s) for s in seeds]
    finally:
        env.close()


def _chunks(seeds: list[int], parts: int) -> list[list[int]]:
    size = max(1, math.ceil(len(seeds) / parts))
    return [seeds[i : i + size] for i in range(0, len(seeds), size)]


def evaluate(
    policy: str | Policy,
    episodes: int,
    seed: int,
    workers: int = 1,
    env_kwargs: Mapping[str, Any] | None = None,
    *,
    policy_options: Mapping[str, Any] | None = None,
    obs_mode: str | None = None,
    progress: bool = False,
    min_start_deg: float = 0.0,
    env_wrapper: EnvWrapper | None = None,
) -> EvalReport:
    """Evaluate a policy on ``episodes`` seeded episodes.

    Parameters
    ----------
    policy : str or Policy
        A :func:`agents.policies.make_policy` spec (``expert``, ``noisy-expert``, ``naive``,
        ``random``, ``PATH.pt``) or a policy object (pickled to the workers when ``workers > 1``).
    episodes : int
        Number of episodes (≥ 1).
    seed : int
        Evaluation seed (≥ 0); episode seeds are :func:`episode_seeds` ``(seed, episodes)``.
    workers : int, default 1
        Worker processes (``spawn`` context); the results do not depend on it.
    env_kwargs : mapping, optional
        Arguments of :class:`cellsim.env.CellRotationEnv`, e.g.
        ``{"ranges": ParamRanges(...)}``; a range ``(v, v)`` pins a parameter.
    policy_options : mapping, optional
        Options of the policy when ``policy`` is a name (e.g. ``{"action_noise": 0.1}``).
    obs_mode : str, optional
        Observation override for policies that do not read it (scripted ones).
    progress : bool, default False
        Show a tqdm progress bar over episodes.
    min_start_deg : float, default 0
        If > 0, play only scenes whose polar body starts at least this far from three o'clock
        [deg]: the episodes are :func:`hard_episode_seeds` ``(seed, episodes, min_start_deg)``
        instead of :func:`episode_seeds` ``(seed, episodes)``.
    env_wrapper : callable, optional
        ``env_wrapper(env) -> env`` applied to every env made (in every worker: picklable),
        e.g. :class:`calibration.loop.MicrographWrapper` to observe through a micrograph. The
        episodes and their seeds are the same with and without it.

    Returns
    -------
    EvalReport
    """
    episodes = _check_int("episodes", episodes, 1)
    seed = _check_int("seed", seed, 0)
    workers = _check_int("workers", workers, 1)
    env_kwargs = dict(env_kwargs or {})
    policy_options = dict(policy_options or {})
    if isinstance(policy, str):
        probe = make_policy(policy, **policy_options)  # fail early, in this process
        name = probe.name
    else:
        probe, name = policy, getattr(policy, "name", type(policy).__name__)
    if min_start_deg:
        seeds = hard_episode_seeds(seed, episodes, min_start_deg, env_kwargs)
    else:
        seeds = episode_seeds(seed, episodes)
    bar = _progress_bar(episodes, f"evaluate {name}", progress)
    try:
        if workers == 1 or episodes == 1:
            results = _play_here(probe, obs_mode, env_wrapper, env_kwargs, seeds, bar)
        else:
            job = policy if isinstance(policy, str) else probe
            results = _play_in_workers(
                job, policy_options, obs_mode, env_kwargs, seeds, env_wrapper, workers, bar
            )
    finally:
        bar.close()
    return EvalReport(episodes=results, policy=name, seed=seed)


def _play_here(
    policy: Policy,
    obs_mode: str | None,
    env_wrapper: EnvWrapper | None,
    env_kwargs: Mapping[str, Any],
    seeds: Sequence[int],
    bar: Any,
) -> list[EpisodeMetrics]:
    """The episodes of ``seeds`` played in this process, in order."""
    results = []
    env = make_policy_env(policy, obs_mode, env_wrapper, **env_kwargs)
    try:
        for s in seeds:
            results.append(run_episode(policy, env, s))
            bar.update(1)
    finally:
        env.close()
    return results


def _play_in_workers(
    job: Any,
    policy_options: Mapping[str, Any],
    obs_mode: str | None,
    env_kwargs: Mapping[str, Any],
    seeds: Sequence[int],
    env_wrapper: EnvWrapper | None,
    workers: int,
    bar: Any,
) -> list[EpisodeMetrics]:
    """The episodes of ``seeds`` played by ``workers`` processes, in seed order."""
    results: list[EpisodeMetrics] = []
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        futures = [
            pool.submit(_run_seeds, job, policy_options, obs_mode, env_kwargs, chunk, env_wrapper)
            for chunk in _chunks(seeds, workers * 4)
        ]
        for fut in futures:  # in seed order
            part = fut.result()
            results.extend(part)
            bar.update(len(part))
    return results


def _check_int(name: str, value: Any, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name} = {value!r} must be an integer ≥ {minimum}")
    if value < minimum:
        raise ValueError(f"{name} = {value!r} must be ≥ {minimum}")
    return int(value)


class _NoBar:
    def update(self, n: int) -> None:
        pass

    def close(self) -> None:
        pass


def _progress_bar(total: int, desc: str, enabled: bool) -> Any:
    if not enabled:
        return _NoBar()
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="ep", leave=False)


def summarize(reports: Iterable[EvalReport]) -> list[dict[str, Any]]:
    """Summaries of several reports with their policy names (for tables)."""
    return [{"policy": r.policy, **r.summary()} for r in reports]
