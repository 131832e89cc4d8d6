"""Small sweeps shared by the sweep tests."""

from __future__ import annotations

import torch

from cellsim.env import STATE_FIELDS
from cellsim.params import load_preset
from cellsim.sweep.cells import SweepTask, checkpoint_label
from cellsim.sweep.spec import build_cells, parse_params

GRID = ("youngs_modulus_pa=8000:12000:2", "holding_pressure_pa=3000,5000")


def expert_sweep(texts=GRID, episodes=3, seed=2, policy="expert", policy_bytes=None, **kw):
    preset = load_preset("porcine")
    axes = parse_params(list(texts), preset.params)
    task = SweepTask(
        metric="evaluate",
        names=tuple(a.name for a in axes),
        base=preset.params,
        base_ranges=preset.ranges,
        policy=policy,
        policy_bytes=policy_bytes,
        episodes=episodes,
        **kw,
    )
    return task, build_cells(axes, seed=seed)


def tiny_checkpoint(path):
    """An untrained state-observation DQN checkpoint (16-16 MLP); returns (label, bytes)."""
    from agents.dqn.checkpoint import save_checkpoint
    from agents.dqn.config import preset
    from agents.dqn.networks import make_network

    cfg = preset("fast", "state").replace(hidden_sizes=(16, 16), stack=1, stroke_memory=False)
    torch.manual_seed(0)
    net = make_network(cfg.network, (len(STATE_FIELDS),), 5, hidden_sizes=cfg.hidden_sizes)
    save_checkpoint(
        path,
        {
            "config": cfg.to_dict(),
            "env_spec": {
                "obs_mode": "state",
                "stack": cfg.stack,
                "obs_shape": [len(STATE_FIELDS)],
                "n_actions": 5,
                "env_kwargs": cfg.env_kwargs(),
            },
            "network": net.state_dict(),
            "counters": {"phase": "done", "updates": 0},
        },
    )
    content = path.read_bytes()
    return checkpoint_label(path.name, content), content
