"""A policy's force and indentation against its demonstrator's on the same scenes.

The goal "less force and indentation than the demonstrations" compares means over successful
episodes. Over different scene sets those means differ by a few percent by chance alone (the
probing expert's 1000 demonstration episodes of seed 10,000 average 14.95 µN; its 1000
evaluation episodes of seed 1, 15.90 µN), as much as the differences being measured. This plays
the demonstrator and each policy on the same ``cellsim evaluate`` scenes and reports, per
policy:

* success and the means over its own successful episodes (what ``cellsim evaluate`` prints);
* the ratio of those means to the demonstrator's on the same scenes;
* the *paired* ratio: the policy's mean over the scenes both solved, over the demonstrator's
  mean on those scenes (a policy that fails the hardest, most force-hungry scenes cannot look
  frugal by leaving them out), with a 95% bootstrap interval over those scenes
  (:data:`BOOTSTRAP_RESAMPLES` resamples; it covers the scenes, not the training seed).

Run: ``.venv/bin/python benchmarks/paired_force.py DIR/best.pt [...] --episodes 1000 --seed 1
--workers 2`` (any names ``cellsim evaluate --policy`` accepts; ``--demonstrator`` defaults to
the probing expert that records the ``fast`` presets' demonstrations). Prints a markdown table
(BENCHMARKS.md, "Force: less total force and indentation than the demonstrations the agent
learned from").
"""

from __future__ import annotations

import argparse

import numpy as np

from agents.evaluate import EpisodeMetrics, evaluate

BOOTSTRAP_RESAMPLES = 5000
"""Resamples of the scenes both solved for the paired ratios' intervals."""


def _ratio_interval(x: np.ndarray, ref: np.ndarray, rng: np.random.Generator) -> list[float]:
    """95% percentile-bootstrap interval of ``x.mean() / ref.mean()`` over paired samples."""
    if len(x) == 0:
        return [float("nan"), float("nan")]
    k = rng.integers(0, len(x), size=(BOOTSTRAP_RESAMPLES, len(x)))
    ratios = x[k].mean(axis=1) / ref[k].mean(axis=1)
    return [float(v) for v in np.percentile(ratios, [2.5, 97.5])]


def _column(episodes: list[EpisodeMetrics], key: str, keep: np.ndarray) -> np.ndarray:
    """One metric of the kept episodes."""
    return np.array([getattr(e, key) for e in episodes])[keep]


def _means(episodes: list[EpisodeMetrics], keep: np.ndarray) -> tuple[float, float]:
    force = _column(episodes, "total_force_n", keep)
    indentation = _column(episodes, "total_indentation_um", keep)
    return float(force.mean()), float(indentation.mean())


def compare(policy: list[EpisodeMetrics], reference: list[EpisodeMetrics]) -> dict[str, float]:
    """The metrics of the module docstring for one policy's episodes against the reference's.

    Both lists hold the same scenes in the same order (the same ``evaluate`` seed and count).
    """
    if [e.seed for e in policy] != [e.seed for e in reference]:
        raise ValueError("the two evaluations played different scenes")
    ok = np.array([e.success for e in policy])
    ref_ok = np.array([e.success for e in reference])
    both = ok & ref_ok
    force, ind = _means(policy, ok)
    ref_force, ref_ind = _means(reference, ref_ok)
    pair_force, pair_ind = _means(policy, both)
    pair_ref_force, pair_ref_ind = _means(reference, both)
    rng = np.random.default_rng(0)
    force_ci, ind_ci = (
        _ratio_interval(_column(policy, key, both), _column(reference, key, both), rng)
        for key in ("total_force_n", "total_indentation_um")
    )
    return {
        "success": float(ok.mean()),
        "force_uN": 1e6 * force,
        "indentation_um": ind,
        "force_ratio": force / ref_force,
        "indentation_ratio": ind / ref_ind,
        "both_solved": int(both.sum()),
        "paired_force_ratio": pair_force / pair_ref_force,
        "paired_indentation_ratio": pair_ind / pair_ref_ind,
        "paired_force_ci95": force_ci,
        "paired_indentation_ci95": ind_ci,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("policies", nargs="+", help="policies to compare (cellsim evaluate names)")
    p.add_argument("--demonstrator", default="probing-expert", help="the reference policy")
    p.add_argument("--episodes", type=int, default=1000)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--workers", type=int, default=1)
    args = p.parse_args()
    reference = evaluate(args.demonstrator, args.episodes, args.seed, args.workers).episodes
    ref_ok = np.array([e.success for e in reference])
    ref_force, ref_ind = _means(reference, ref_ok)
    print(f"{args.episodes} scenes of evaluation seed {args.seed}\n")
    print(
        "| policy | success | force [µN] | indentation [µm] | force / demonstrator's |"
        " indentation / demonstrator's | scenes both solved | paired force ratio [95% CI] |"
        " paired indentation ratio [95% CI] |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    print(
        f"| {args.demonstrator} (the reference) | {ref_ok.mean():.1%} | {1e6 * ref_force:.2f} |"
        f" {ref_ind:.0f} | 1 | 1 | | | |"
    )
    for name in args.policies:
        episodes = evaluate(name, args.episodes, args.seed, args.workers).episodes
        m = compare(episodes, reference)
        print(
            f"| {name} | {m['success']:.1%} | {m['force_uN']:.2f} | {m['indentation_um']:.0f} |"
            f" {m['force_ratio']:.3f} | {m['indentation_ratio']:.3f} | {m['both_solved']} |"
            f" {m['paired_force_ratio']:.3f} {_interval(m['paired_force_ci95'])} |"
            f" {m['paired_indentation_ratio']:.3f} {_interval(m['paired_indentation_ci95'])} |"
        )


def _interval(ci: list[float]) -> str:
    return f"[{ci[0]:.3f}, {ci[1]:.3f}]"


if __name__ == "__main__":
    main()
