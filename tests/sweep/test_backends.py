"""The same sweep gives the same table on every backend and with any number of workers."""

import pytest

from cellsim.errors import CellsimError
from cellsim.params import load_preset
from cellsim.sweep.backends import LocalBackend, RayBackend, make_backend
from cellsim.sweep.cells import SweepTask
from cellsim.sweep.runner import run_sweep
from cellsim.sweep.spec import build_cells, parse_params
from tests.sweep.helpers import expert_sweep, tiny_checkpoint


def _threshold_sweep():
    preset = load_preset("porcine")
    axes = parse_params(["youngs_modulus_pa=8000:12000:3", "mu_injection=0.11:0.2:3"])
    task = SweepTask(
        metric="threshold",
        names=tuple(a.name for a in axes),
        base=preset.params,
        base_ranges=preset.ranges,
        angles_deg=(0.0, 20.0, 95.0, 160.0),
    )
    return task, build_cells(axes, seed=1)


@pytest.mark.parametrize("make", [_threshold_sweep, expert_sweep], ids=["threshold", "expert"])
def test_local_pool_gives_the_in_process_table(tmp_path, make):
    task, cells = make()
    one = run_sweep(task, cells, tmp_path / "one.csv", backend=LocalBackend(1))
    two = run_sweep(task, cells, tmp_path / "two.csv", backend=LocalBackend(2))
    assert (tmp_path / "one.csv").read_bytes() == (tmp_path / "two.csv").read_bytes()
    assert one.rows == two.rows
    assert len({r["seed"] for r in one.rows}) == len(cells)


def test_backend_options_are_checked():
    with pytest.raises(CellsimError, match="--workers 0"):
        make_backend("local", workers=0)
    with pytest.raises(CellsimError, match="--address is for --backend ray"):
        make_backend("local", address="auto")
    with pytest.raises(CellsimError, match="choose one of local, ray"):
        make_backend("slurm")
    with pytest.raises(CellsimError, match="--cpus-per-task"):
        RayBackend(cpus_per_task=0)
    with pytest.raises(CellsimError, match="--max-retries"):
        RayBackend(max_retries=-1)


@pytest.fixture(scope="module")
def ray_session():
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


@pytest.mark.slow
def test_ray_gives_the_local_tables(tmp_path, ray_session):
    ckpt = tmp_path / "model.pt"
    label, content = tiny_checkpoint(ckpt)
    sweeps = {
        "threshold": _threshold_sweep(),
        "expert": expert_sweep(),
        "dqn": expert_sweep(episodes=2, policy=label, policy_bytes=content),
    }
    for name, (task, cells) in sweeps.items():
        run_sweep(task, cells, tmp_path / f"{name}_local.csv", backend=LocalBackend(1))
    # The checkpoint reaches the Ray workers through the object store, not the filesystem.
    ckpt.unlink()
    for name, (task, cells) in sweeps.items():
        run_sweep(task, cells, tmp_path / f"{name}_ray.csv", backend=RayBackend(workers=2))
        local = (tmp_path / f"{name}_local.csv").read_bytes()
        assert (tmp_path / f"{name}_ray.csv").read_bytes() == local, name
    assert ray_session.is_initialized()  # a session it did not start is left running


def test_unreachable_ray_address_fails_fast_with_one_line():
    import socket

    from cellsim.sweep.backends import _check_reachable

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # closed again below: nobody listens there
    with pytest.raises(CellsimError, match=f"--address 127.0.0.1:{port}: cannot reach"):
        _check_reachable(f"127.0.0.1:{port}")
    with pytest.raises(CellsimError, match="cannot reach"):
        _check_reachable(f"ray://127.0.0.1:{port}")
    _check_reachable("auto")  # resolved by Ray itself, not checked here
