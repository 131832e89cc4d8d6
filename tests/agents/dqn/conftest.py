"""Shared fixtures: a small expert demonstrations file (recorded once per session)."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def expert_demos(tmp_path_factory):
    """Path of 30 expert episodes (≈ 10,000 transitions) in the cellsim-demos/1 format."""
    from agents.demos import record_demos, save_demos

    path = tmp_path_factory.mktemp("demos") / "expert30.npz"
    save_demos(record_demos("expert", 30, seed=1234), path)
    return path
