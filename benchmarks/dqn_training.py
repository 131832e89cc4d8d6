"""Throughput of DQN training on this CPU: updates/s per network, env steps/s, where time goes.

Part 1 — one update (forward of s, s' through the online and target nets, Huber loss, backward,
clipping, Adam) on a batch of 64, for the ``paper`` (Fig. 4, 4×80×80 uint8), ``nature`` and
``small`` (the 2013 DQN) and ``mlp`` (state vector) networks, with 1 and 2 torch threads, Double
DQN on; the pixel networks also with the frames in the channels-first layout their forward pass
used before it converted them to channels-last (``layout`` column). The anchor is the env alone:
random-action steps/s of ``CellRotation-v0`` in the same observation mode; the ratio says how
many env steps one update costs.

Part 1b — the ``fast`` state recipe's own update (its batch of 512 stacked 17-field state
vectors, advantage learning), with the recipe's 256×256 MLP and two narrower ones, on one torch
thread (the default, ``torch_threads = 1``) and on one per physical core (``torch_threads = 0``):
how long the recipe's ≈ 58,000 updates take depends on this CPU's matrix-multiply speed and
cores.

Part 1c — choosing one action (one observation through the preset's MLP), with torch and with
the numpy forward pass acting and greedy evaluations use (``agents.dqn.networks.numpy_forward``).

Part 1d — the pixel preset's state estimator (:mod:`agents.dqn.estimator`): the image moments
of one frame and of 128 (numpy, against the torch code they replaced), one step-0 update (a
batch of 128 stacks of 4×80×80 frames, both cores) with the moments computed per batch and once
per frame, and reading one stack while acting (one thread and both) with both frames' moments
and with the older frame's kept (``EstimatedObservation``), against the pixel env's own step.

Part 2 — a short real run of :func:`agents.dqn.train.train` with the ``fast`` recipe
(``--obs pixels`` or ``state``; 100 step-1 updates, ``--steps`` step-2 env steps, pixels with a
200-update step 0) and its split of the wall time into step 0, acting, env, estimating, storing,
sampling, updating, checkpointing (the final checkpoint only, the replay memory included) and
held-out evaluations.

Run: ``.venv/bin/python benchmarks/dqn_training.py [--obs pixels|state|both] [--steps 3000]``
"""

from __future__ import annotations

import argparse
import copy
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

import cellsim
from agents.dqn.buffers import TensorBatch
from agents.dqn.config import preset, resolve_threads
from agents.dqn.losses import dqn_loss
from agents.dqn.networks import make_network, numpy_forward
from agents.dqn.train import train


def env_steps_per_s(obs_mode: str, stack: int, steps: int = 3000) -> float:
    env = cellsim.make_env(stack=stack, obs_mode=obs_mode)
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    t0 = time.perf_counter()
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(int(rng.integers(5)))
        if term or trunc:
            env.reset()
    return steps / (time.perf_counter() - t0)


class ChannelsFirst(torch.nn.Module):
    """A pixel network run on channels-first (NCHW) frames, as before the channels-last change."""

    def __init__(self, net: torch.nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Q-values of a ``uint8`` batch, the frames left channels-first."""
        return self.net.head(self.net.features(obs.float() / 255.0))


def updates_per_s(
    name: str,
    shape: tuple[int, ...],
    threads: int,
    n: int,
    channels_first: bool = False,
    batch_size: int = 64,
    hidden_sizes: tuple[int, ...] = (256, 256),
    advantage_alpha: float = 0.0,
) -> float:
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    net = make_network(name, shape, 5, hidden_sizes=hidden_sizes)
    if channels_first:
        net = ChannelsFirst(net)
    target = copy.deepcopy(net)
    opt = torch.optim.Adam(net.parameters(), lr=1e-4)
    b = batch_size
    if len(shape) == 3:
        obs = torch.randint(0, 256, (b, *shape), dtype=torch.uint8)
    else:
        obs = torch.randn(b, *shape)
    batch = TensorBatch(
        obs=obs,
        actions=torch.randint(0, 5, (b,)),
        rewards=torch.zeros(b),
        returns=torch.randn(b),
        next_obs=obs.flip(0),
        discounts=torch.full((b,), 0.97),
        is_demo=torch.arange(b) >= b * 6 // 10,
        cost_returns=torch.zeros(b),
    )
    for i in range(n + 3):
        if i == 3:
            t0 = time.perf_counter()
        terms = dqn_loss(
            net, target, batch, double_dqn=True, margin_weight=1.0, advantage_alpha=advantage_alpha
        )
        opt.zero_grad()
        terms.total.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 10.0)
        opt.step()
    return n / (time.perf_counter() - t0)


def state_preset_updates(anchor: float) -> None:
    """Part 1b: the ``fast`` state preset's own update, with its MLP and with narrower ones."""
    cfg = preset("fast", "state")
    env = cellsim.make_env(**cfg.env_kwargs())
    shape = tuple(env.observation_space.shape)
    env.close()
    dims = "×".join(map(str, shape))
    print(f"\n## Part 1b: the `fast` state preset's update (batch {cfg.batch_size}, input "
          f"{dims}, Double DQN, advantage learning, margin loss)\n")  # fmt: skip
    print(
        "| hidden sizes | threads | updates/s | ms per update | anchor: env steps/s |"
        " env steps per update |"
    )
    print("|---|---|---|---|---|---|")
    for hidden in (cfg.hidden_sizes, (192, 192), (128, 128)):
        for threads in sorted({1, resolve_threads(0)}):
            ups = updates_per_s(
                "mlp", shape, threads, 100, batch_size=cfg.batch_size, hidden_sizes=hidden,
                advantage_alpha=cfg.advantage_alpha,
            )  # fmt: skip
            print(f"| {'×'.join(map(str, hidden))} | {threads} | {ups:.1f} | {1e3 / ups:.1f} | "
                  f"{anchor:.0f} | {anchor / ups:.0f} |")  # fmt: skip
    torch.set_num_threads(resolve_threads(cfg.torch_threads))


def state_preset_acting(anchor: float, n: int = 5000) -> None:
    """Part 1c: choosing one action with the preset's MLP, torch against numpy."""
    cfg = preset("fast", "state")
    env = cellsim.make_env(**cfg.env_kwargs())
    obs, _ = env.reset(seed=0)
    env.close()
    torch.manual_seed(0)
    net = make_network("mlp", obs.shape, 5, hidden_sizes=cfg.hidden_sizes)
    fast = numpy_forward(net)

    def torch_act() -> int:
        with torch.inference_mode():
            return int(net(torch.as_tensor(obs).unsqueeze(0)).argmax())

    def numpy_act() -> int:
        return int(np.argmax(fast(obs)))

    assert torch_act() == numpy_act()
    print("\n## Part 1c: one action of the `fast` state preset's MLP (one observation)\n")
    print("| forward pass | µs per action | anchor: µs per env step | × env step |")
    print("|---|---|---|---|")
    for name, act in (("torch", torch_act), ("numpy (`numpy_forward`)", numpy_act)):
        for _ in range(100):
            act()
        t0 = time.perf_counter()
        for _ in range(n):
            act()
        us = 1e6 * (time.perf_counter() - t0) / n
        print(f"| {name} | {us:.1f} | {1e6 / anchor:.1f} | {us * anchor / 1e6:.2f} |")


def _torch_frame_moments(frames: torch.Tensor) -> torch.Tensor:
    """The torch version of :func:`~agents.dqn.estimator.frame_moments` it replaced (anchor)."""
    from agents.dqn.estimator import _WEIGHTS, _basis

    n, h, w = frames.shape
    weight = torch.from_numpy(_WEIGHTS)[frames.reshape(n, h * w).long()]  # (n, HW, 5)
    raw = weight.transpose(1, 2) @ torch.from_numpy(_basis(h, w).T.copy())  # (n, 5, 6)
    area = raw[..., 0] + 1e-3
    mx, my = raw[..., 1] / area, raw[..., 2] / area
    vx, vy = raw[..., 3] / area - mx * mx, raw[..., 4] / area - my * my
    cxy = raw[..., 5] / area - mx * my
    moments = torch.stack([area * (10.0 / (h * w)), mx, my, vx * 10.0, vy * 10.0, cxy * 10.0], 2)
    return moments.reshape(n, -1)


def estimator_speed(anchor: float) -> None:
    """Part 1d: the state estimator's step-0 update and its per-step reading of the frames."""
    from agents.dqn.estimator import EstimatedObservation, StateEstimator, frame_moments

    torch.manual_seed(0)
    est = StateEstimator(4)
    opt = torch.optim.Adam(est.parameters(), lr=1e-3)
    env = cellsim.make_env(stack=4, obs_mode="pixels")  # real frames of one random walk
    rng = np.random.default_rng(0)
    stacks = [env.reset(seed=0)[0]]
    while len(stacks) < 400:
        obs, _, term, trunc, _ = env.step(int(rng.integers(5)))
        stacks.append(env.reset()[0] if term or trunc else obs)
    stacks = np.stack(stacks)
    batch = torch.from_numpy(stacks[:128])
    per_frame = frame_moments(stacks[:, -1])
    gap = float((_torch_frame_moments(batch[:, -1]) - per_frame[:128]).abs().max())
    print("\n## Part 1d: the pixel preset's state estimator\n")
    print(f"(numpy and torch moments of the same 128 frames differ by at most {gap:.1e})\n")
    print("| operation | threads | per second | ms each | anchor: pixel env steps/s | × env step |")
    print("|---|---|---|---|---|---|")
    target = torch.zeros(128, 14)

    def fit_update(moments: torch.Tensor | None) -> None:
        loss = torch.nn.functional.mse_loss(est(batch, moments), target)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    known = torch.cat([per_frame[:128], per_frame[:128]], 1)  # the cost, not the numbers
    online = EstimatedObservation(est, 4)
    step = iter(range(10**9))

    def read_online() -> None:
        i = next(step) % len(stacks)
        if i == 0:
            online.reset()
        online(stacks[i])

    one = torch.from_numpy(stacks[:1, -1].copy())
    rows = [
        ("moments of one frame, torch (the old code)", lambda: _torch_frame_moments(one), 300, 1),
        ("moments of one frame, numpy", lambda: frame_moments(one), 300, 1),
        ("moments of 128 frames, torch (the old code)", lambda: _torch_frame_moments(batch[:, -1]),
         20, 1),
        ("moments of 128 frames, numpy", lambda: frame_moments(batch[:, -1]), 20, 1),
        ("step-0 update, batch 128, moments per batch (numpy)", lambda: fit_update(None),
         10, resolve_threads(0)),
        ("step-0 update, batch 128, moments computed once per frame", lambda: fit_update(known),
         10, resolve_threads(0)),
    ]  # fmt: skip
    for t in (1, 2):
        rows.append(("reading one stack, both frames' moments", lambda: est.estimate(stacks[7]),
                     300, t))  # fmt: skip
        rows.append(("reading one stack while acting (`EstimatedObservation`)", read_online,
                     300, t))  # fmt: skip
    for name, fn, n, threads in rows:
        torch.set_num_threads(threads)
        fn()
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        rate = n / (time.perf_counter() - t0)
        print(f"| {name} | {threads} | {rate:.1f} | {1e3 / rate:.2f} | {anchor:.0f} | "
              f"{anchor / rate:.2f} |")  # fmt: skip
    torch.set_num_threads(resolve_threads(0))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--obs", choices=("pixels", "state", "both"), default="both")
    parser.add_argument("--steps", type=int, default=3000, help="env steps of the part-2 run")
    parser.add_argument("--demos", help="demonstrations .npz (default: record 20 expert episodes)")
    args = parser.parse_args()
    modes = ("state", "pixels") if args.obs == "both" else (args.obs,)

    print("## Part 1: one update on a batch of 64 (Double DQN, margin loss)\n")
    cols = ("network", "input", "layout", "threads", "updates/s", "anchor: env steps/s")
    print("| " + " | ".join(cols) + " | env steps per update |")
    print("|---|---|---|---|---|---|---|")
    anchors = {m: env_steps_per_s(m, 4 if m == "pixels" else 1) for m in modes}
    for mode in modes:
        nets = [(n, first) for n in ("paper", "nature", "small") for first in (True, False)]
        for name, first in nets if mode == "pixels" else [("mlp", False)]:
            shape = (4, 80, 80) if mode == "pixels" else (12,)
            layout = "-" if mode == "state" else "channels-first" if first else "channels-last"
            for threads in (1, 2):
                ups = updates_per_s(name, shape, threads, 40 if mode == "pixels" else 400, first)
                dims = "×".join(map(str, shape))
                print(f"| {name} | {dims} | {layout} | {threads} | {ups:.1f} | "
                      f"{anchors[mode]:.0f} | {anchors[mode] / ups:.1f} |")  # fmt: skip

    if "state" in modes:
        state_preset_updates(anchors["state"])
        state_preset_acting(anchors["state"])
    if "pixels" in modes:
        estimator_speed(anchors["pixels"])

    demos = args.demos
    with tempfile.TemporaryDirectory() as tmp:
        if demos is None:
            from agents.demos import record_demos, save_demos

            demos = str(Path(tmp) / "demos.npz")
            save_demos(record_demos("expert", 20, seed=4321), demos)
        print("\n## Part 2: short `fast` runs of the training loop\n")
        keys = ("step0", "act", "env", "estimate", "store", "sample", "update", "checkpoint",
                "evaluate")  # fmt: skip
        print("| obs | env steps | updates | env steps/s | updates/s | " + " | ".join(keys) + " |")
        print("|---|---|---|---|---|" + "---|" * len(keys))
        for mode in modes:
            cfg = preset("fast", mode).replace(
                pretrain_updates=100, train_env_steps=args.steps, learning_starts=500,
                checkpoint_interval=10**6,
            )  # fmt: skip
            if cfg.state_estimator:
                cfg = cfg.replace(estimator_updates=200)
            res = train(cfg, Path(tmp) / f"run-{mode}", demos=demos)
            s = res.summary
            t = s["time_s"]
            total = sum(t.values())
            split = " | ".join(f"{100 * t[k] / total:.0f}%" for k in keys)
            c = s["counters"]
            print(f"| {mode} | {c['env_steps']} | {c['updates'] - 100} | "
                  f"{s['interact_env_steps_per_s']:.0f} | {s['interact_updates_per_s']:.1f} | "
                  f"{split} |")  # fmt: skip


if __name__ == "__main__":
    main()
