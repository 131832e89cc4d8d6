"""Memory of the DQN replay memory for the paper's 50,000 pixel transitions (4×80×80 stacks).

Fills a :class:`agents.dqn.buffers.FrameReplay` of 50,000 frame slots with 80×80 uint8 frames
in episodes of 300 steps, and reports its array bytes, the process's resident-memory growth
while filling it, and the anchor: the bytes the same transitions would take stored as
``(s, s')`` stacks (the naive layout, 2 × 4 frames per transition), with the ratio. Also times
the sampling of a 64-transition batch (38 agent + 26 demonstrations) against a plain uniform
gather of 64 precomputed stacks as the anchor.

Run: ``.venv/bin/python benchmarks/dqn_memory.py [--capacity 50000]``
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from agents.dqn.buffers import FrameReplay, MixedSampler


def rss_bytes() -> int:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * 4096


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--capacity", type=int, default=50_000)
    parser.add_argument("--episode-steps", type=int, default=300)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    frame_pool = rng.integers(0, 256, size=(64, 80, 80), dtype=np.uint8)

    before = rss_bytes()
    buf = FrameReplay(args.capacity, (80, 80), stack=4)
    t0 = time.perf_counter()
    n = 0
    while n < args.capacity:
        buf.start_episode(frame_pool[n % 64][None].repeat(4, 0))
        for t in range(args.episode_steps):
            last = t == args.episode_steps - 1
            buf.add(int(t % 5), 0.1, frame_pool[(n + t) % 64][None], last, False)
        n += args.episode_steps + 1
    fill_s = time.perf_counter() - t0
    grown = rss_bytes() - before
    transitions = buf.n_transitions
    naive = transitions * 2 * 4 * 80 * 80

    demos = FrameReplay(20_000, (80, 80), stack=4)
    demos.start_episode(frame_pool[0][None])
    for t in range(19_990):
        demos.add(0, 0.0, frame_pool[t % 64][None], False, False)
    sampler = MixedSampler(buf, demos, 64, 0.4)
    reps = 300
    t0 = time.perf_counter()
    for _ in range(reps):
        sampler.sample(rng)
    mixed_us = (time.perf_counter() - t0) / reps * 1e6
    stacks = rng.integers(0, 256, size=(2000, 4, 80, 80), dtype=np.uint8)
    t0 = time.perf_counter()
    for _ in range(reps):
        idx = rng.integers(0, 2000, 64)
        stacks[idx].copy()
        stacks[idx].copy()
    anchor_us = (time.perf_counter() - t0) / reps * 1e6

    print("| quantity | value |\n|---|---|")
    print(f"| transitions stored | {transitions:,} (capacity {args.capacity:,} frame slots) |")
    print(f"| replay array bytes | {buf.nbytes / 1e6:.1f} MB |")
    print(f"| resident memory growth while filling | {grown / 1e6:.1f} MB |")
    print(f"| anchor: same transitions as (s, s') stacks | {naive / 1e6:.1f} MB |")
    print(f"| ratio anchor / frame-once | {naive / buf.nbytes:.2f}× |")
    print(
        f"| goal: under 400 MB | {'met' if buf.nbytes < 400e6 and grown < 400e6 else 'NOT met'} |"
    )
    print(f"| fill time | {fill_s:.2f} s ({transitions / fill_s:,.0f} transitions/s) |")
    print(f"| mixed batch of 64 (38 + 26, stacks rebuilt, n-step=1) | {mixed_us:.0f} µs |")
    print(f"| anchor: gather 64 precomputed (s, s') stacks | {anchor_us:.0f} µs |")
    print(f"| ratio sample / anchor | {mixed_us / anchor_us:.2f}× |")


if __name__ == "__main__":
    main()
