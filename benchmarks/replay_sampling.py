"""Cost of drawing one training batch from the replay memories, against one network update.

The ``fast`` state preset draws a batch of 512 every 8 env steps: 410 from the agent's replay
memory (100,000 slots, full) and 102 from the demonstration buffer (1,000 probing-expert-sized
episodes), stacks of 4 state vectors, 5-step returns. The anchor is one update of the preset's
MLP (256×256, Double DQN, margin loss, advantage learning) on such a batch, on one thread.

"before" repeats the check the sampler used to make on every draw (a scan of the whole memory
for a sampleable slot), to show what removing it saved.

Run: ``.venv/bin/python benchmarks/replay_sampling.py [--repeats 300]``
"""

from __future__ import annotations

import argparse
import copy
import time

import numpy as np
import torch

from agents.dqn.buffers import FrameReplay, MixedSampler
from agents.dqn.config import preset
from agents.dqn.losses import dqn_loss
from agents.dqn.networks import make_network


def filled(capacity: int, episodes_len: int, rng: np.random.Generator) -> FrameReplay:
    """A memory of ``capacity`` 13-field slots holding random episodes of ``episodes_len``."""
    buf = FrameReplay(capacity, (13,), 4, dtype=np.float32, gamma=0.98, n_step=5)
    written = 0
    while written < capacity * 1.1:  # wrap once, as a full run's memory has
        buf.start_episode(rng.standard_normal((4, 13)).astype(np.float32))
        for t in range(episodes_len):
            obs = rng.standard_normal((4, 13)).astype(np.float32)
            last = t == episodes_len - 1
            buf.add(int(rng.integers(5)), float(rng.standard_normal()), obs, False, last)
        written += episodes_len + 1
    return buf


def per_call_ms(fn, repeats: int) -> float:
    for _ in range(10):
        fn()
    t0 = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - t0) / repeats * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=300, help="batches timed per variant")
    args = parser.parse_args()
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    cfg = preset("fast", "state")
    agent = filled(cfg.buffer_size, 330, rng)
    demos = filled(330_000, 330, rng)
    sampler = MixedSampler(agent, demos, cfg.batch_size, cfg.demo_fraction)

    def before() -> None:
        for buf in (agent, demos):  # the per-draw scan the sampler no longer makes
            buf._valid(np.arange(buf.size)).any()
        sampler.sample(rng)

    net = make_network("mlp", (4, 13), 5, hidden_sizes=cfg.hidden_sizes)
    target = copy.deepcopy(net).requires_grad_(False)
    opt = torch.optim.Adam(net.parameters(), lr=1e-3, fused=True)
    batch = sampler.sample(rng)

    def update() -> None:
        terms = dqn_loss(net, target, batch, double_dqn=True, margin_weight=cfg.margin_weight,
                         advantage_alpha=cfg.advantage_alpha)  # fmt: skip
        opt.zero_grad(set_to_none=True)
        terms.total.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), cfg.max_grad_norm)
        opt.step()

    upd = per_call_ms(update, args.repeats)
    now = per_call_ms(lambda: sampler.sample(rng), args.repeats)
    old = per_call_ms(before, args.repeats)
    print(f"batch {cfg.batch_size} ({sampler.n_agent} agent + {sampler.n_demo} demonstrations), "
          f"memories of {agent.size:,} and {demos.size:,} slots\n")  # fmt: skip
    print("| what | ms per batch | ÷ one update |")
    print("|---|---|---|")
    print(f"| anchor: one MLP update | {upd:.2f} | 1.00 |")
    print(f"| sample (now) | {now:.2f} | {now / upd:.2f} |")
    print(f"| sample with the per-draw scan (before) | {old:.2f} | {old / upd:.2f} |")


if __name__ == "__main__":
    main()
