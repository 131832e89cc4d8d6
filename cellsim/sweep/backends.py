"""Where sweep cells run: a process pool on this machine, or Ray tasks on a cluster.

Both backends take a task and cells and yield
``(cell, rows)`` as cells finish, in completion order; the table is sorted by cell at the end,
and each cell's numbers depend only on the task and the cell (its seed), so the backend and the
number of workers never change the table.

* ``local`` (:class:`LocalBackend`): ``workers=1`` runs the cells in this process; more workers
  use a ``concurrent.futures.ProcessPoolExecutor`` with the ``forkserver`` start method (``spawn``
  where forkserver is not available), the task shipped once to each worker by the pool
  initializer. Workers ignore Ctrl-C; the driver stops them and keeps every finished cell.
* ``ray`` (:class:`RayBackend`, needs ``cellsim[distributed]``): each cell is a Ray task asking
  for ``cpus_per_task`` CPUs and retried up to ``max_retries`` times when its worker dies; the
  task (with a DQN checkpoint's bytes) is put once in Ray's object store, so nodes need no shared
  filesystem, only cellsim installed. ``address`` connects to a running cluster (``"auto"``,
  ``"HOST:6379"`` or ``"ray://HOST:10001"``); without it a local Ray instance with ``workers``
  CPUs is started and shut down afterwards. An already initialised Ray session is used as is.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import socket
from collections.abc import Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Protocol

from cellsim.errors import CellsimError, require
from cellsim.sweep.spec import Cell

__all__ = ["BACKENDS", "LocalBackend", "RayBackend", "make_backend"]

BACKENDS: tuple[str, ...] = ("local", "ray")
"""Names of the backends."""

Result = tuple[Cell, list[dict[str, Any]]]


class Task(Protocol):
    """What a backend runs: a picklable object that computes one cell's rows.

    :class:`cellsim.sweep.cells.Task` (a parameter sweep) and
    :class:`cellsim.sweep.seeds.SeedsTask` (training seeds) are the two.
    """

    @property
    def preload(self) -> tuple[str, ...]:
        """Modules a pool worker imports before its first cell."""

    def run(self, cell: Cell) -> list[dict[str, Any]]:
        """The cell's rows."""


_WORKER_TASK: Task | None = None
"""The sweep task of this pool worker process (set by :func:`_init_worker`)."""


def _init_worker(task: Task) -> None:
    global _WORKER_TASK
    # Ctrl-C reaches the whole process group; the driver decides what to do with the workers.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _WORKER_TASK = task


def _pool_run_cell(cell: Cell) -> list[dict[str, Any]]:
    assert _WORKER_TASK is not None, "pool worker not initialised"
    return _WORKER_TASK.run(cell)


def _context() -> multiprocessing.context.BaseContext:
    # forkserver: no fork of a driver that may hold threads (tqdm, Ray, torch); spawn elsewhere.
    methods = multiprocessing.get_all_start_methods()
    return multiprocessing.get_context("forkserver" if "forkserver" in methods else "spawn")


class LocalBackend:
    """Run cells on this machine.

    Parameters
    ----------
    workers : int, default 1
        Processes; 1 runs the cells in the calling process.

    Raises
    ------
    CellsimError
        If ``workers`` < 1.
    """

    name = "local"

    def __init__(self, workers: int = 1) -> None:
        if int(workers) < 1:
            raise CellsimError(f"--workers {workers}: must be ≥ 1")
        self.workers = int(workers)

    def run(self, task: Task, cells: Sequence[Cell]) -> Iterator[Result]:
        """Yield ``(cell, rows)`` for every cell, as they finish.

        Parameters
        ----------
        task : Task
            What each cell computes.
        cells : sequence of Cell
            The cells to run.

        Yields
        ------
        tuple of (Cell, list of dict)
            A finished cell and its rows.
        """
        if self.workers == 1 or len(cells) <= 1:
            for cell in cells:
                yield cell, task.run(cell)
            return
        ctx = _context()
        if ctx.get_start_method() == "forkserver":
            # Workers fork from a server that has already imported what the task needs.
            ctx.set_forkserver_preload(list(task.preload))
        pool = ProcessPoolExecutor(
            max_workers=min(self.workers, len(cells)),
            mp_context=ctx,
            initializer=_init_worker,
            initargs=(task,),
        )
        todo = list(cells)[::-1]
        pending: dict[Future[list[dict[str, Any]]], Cell] = {}
        finished = False
        try:
            while todo or pending:
                # Keep two cells per worker queued: the pool never idles, few cells are in flight.
                while todo and len(pending) < 2 * self.workers:
                    cell = todo.pop()
                    pending[pool.submit(_pool_run_cell, cell)] = cell
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for future in sorted(done, key=lambda f: pending[f].index):
                    cell = pending.pop(future)
                    try:
                        rows = future.result()
                    except BrokenProcessPool:
                        raise CellsimError(
                            f"a sweep worker process died while running cell {cell.index};"
                            " the finished cells are saved, rerun the same command to resume"
                        ) from None
                    yield cell, rows
            finished = True
        finally:
            if finished:
                pool.shutdown(wait=True)
            else:  # interrupted or failed: stop the workers now, the running cells are lost
                procs = list((getattr(pool, "_processes", None) or {}).values())
                pool.shutdown(wait=False, cancel_futures=True)
                for proc in procs:
                    proc.terminate()
                for proc in procs:
                    proc.join(timeout=5.0)


class RayBackend:
    """Run cells as Ray tasks.

    Parameters
    ----------
    address : str, optional
        Cluster address for ``ray.init`` (``"auto"``, ``"HOST:6379"``, ``"ray://HOST:10001"``);
        ``None`` starts a local instance (or uses an initialised session).
    workers : int, optional
        CPUs of a local instance, and the number of cells in flight at once (twice that are
        queued); default: every CPU of the cluster divided by ``cpus_per_task``.
    cpus_per_task : float, default 1
        CPUs Ray reserves for each cell.
    max_retries : int, default 3
        Times a cell is retried when its worker process or node dies.

    Raises
    ------
    CellsimError
        On a bad ``workers``/``cpus_per_task``/``max_retries``, or ray missing.
    """

    name = "ray"

    def __init__(
        self,
        address: str | None = None,
        workers: int | None = None,
        cpus_per_task: float = 1.0,
        max_retries: int = 3,
    ) -> None:
        if workers is not None and int(workers) < 1:
            raise CellsimError(f"--workers {workers}: must be ≥ 1")
        if not float(cpus_per_task) > 0:
            raise CellsimError(f"--cpus-per-task {cpus_per_task}: must be > 0")
        if int(max_retries) < 0:
            raise CellsimError(f"--max-retries {max_retries}: must be ≥ 0")
        self.address = address
        self.workers = None if workers is None else int(workers)
        self.cpus_per_task = float(cpus_per_task)
        self.max_retries = int(max_retries)
        require("ray", "distributed")

    def _connect(self, ray: Any) -> bool:
        """Initialise Ray; returns whether this backend started it (and must shut it down)."""
        if ray.is_initialized():
            return False
        kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
        if self.address:
            _check_reachable(self.address)
        try:
            if self.address:
                ray.init(address=self.address, **kwargs)
            else:
                ray.init(num_cpus=self.workers or os.cpu_count() or 1, **kwargs)
        except ConnectionError as exc:
            message = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise CellsimError(
                f"cannot reach the Ray cluster at {self.address!r}: {message}"
            ) from None
        return True

    def run(self, task: Task, cells: Sequence[Cell]) -> Iterator[Result]:
        """Yield ``(cell, rows)`` for every cell, as the Ray tasks finish.

        Parameters
        ----------
        task : Task
            What each cell computes (put once in the object store).
        cells : sequence of Cell
            The cells to run.

        Yields
        ------
        tuple of (Cell, list of dict)
            A finished cell and its rows.
        """
        if not cells:
            return
        ray = require("ray", "distributed")
        started = self._connect(ray)
        pending: dict[Any, Cell] = {}
        try:
            slots = self.workers
            if slots is None:
                cpus = float(ray.cluster_resources().get("CPU", 1.0))
                slots = max(1, int(cpus // self.cpus_per_task))
            remote = ray.remote(
                num_cpus=self.cpus_per_task, max_retries=self.max_retries, retry_exceptions=False
            )(_ray_run_cell)
            task_ref = ray.put(task)  # one copy in the object store, fetched once per node
            todo = list(cells)[::-1]
            while todo or pending:
                while todo and len(pending) < 2 * slots:
                    cell = todo.pop()
                    pending[remote.remote(task_ref, cell)] = cell
                done, _ = ray.wait(list(pending), num_returns=1)
                for ref in done:
                    cell = pending.pop(ref)
                    try:
                        rows = ray.get(ref)
                    except ray.exceptions.RayTaskError as exc:
                        cause = exc.cause if getattr(exc, "cause", None) is not None else exc
                        if isinstance(cause, (CellsimError, ValueError)):
                            raise cause from None
                        raise CellsimError(
                            f"cell {cell.index} failed on a Ray worker:"
                            f" {type(cause).__name__}: {str(cause).splitlines()[0]}"
                        ) from None
                    except ray.exceptions.RayError as exc:
                        raise CellsimError(
                            f"cell {cell.index} was lost by Ray after {self.max_retries}"
                            f" retries ({type(exc).__name__}); the finished cells are saved,"
                            " rerun the same command to resume"
                        ) from None
                    yield cell, rows
        finally:
            for ref in pending:
                ray.cancel(ref, force=True)
            if started:
                ray.shutdown()


def _check_reachable(address: str) -> None:
    """Fail fast on a ``HOST:PORT`` nobody listens on (ray.init would retry for minutes)."""
    hostport = address.split("://", 1)[-1]
    host, sep, port = hostport.rpartition(":")
    if not sep or not port.isdigit():
        return  # "auto", or a form Ray resolves itself
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=5.0).close()
    except OSError as exc:
        raise CellsimError(
            f"--address {address}: cannot reach a Ray cluster there ({exc.strerror or exc});"
            " start one with `ray start --head` or check the host and port"
        ) from None


def _ray_run_cell(task: Task, cell: Cell) -> list[dict[str, Any]]:
    return task.run(cell)


def make_backend(
    name: str,
    workers: int | None = None,
    address: str | None = None,
    cpus_per_task: float = 1.0,
    max_retries: int = 3,
) -> LocalBackend | RayBackend:
    """Build a backend by name.

    Parameters
    ----------
    name : {"local", "ray"}
        The backend.
    workers : int, optional
        Worker processes (local, default 1) or cells in flight (ray, default all CPUs).
    address : str, optional
        Ray cluster address (ray only).
    cpus_per_task : float, default 1
        CPUs per cell (ray only).
    max_retries : int, default 3
        Retries of a cell whose worker died (ray only).

    Returns
    -------
    LocalBackend or RayBackend

    Raises
    ------
    CellsimError
        On an unknown name or an option the backend does not take.
    """
    if name == "local":
        if address:
            raise CellsimError("--address is for --backend ray")
        return LocalBackend(1 if workers is None else workers)
    if name == "ray":
        return RayBackend(address, workers, cpus_per_task, max_retries)
    raise CellsimError(f"--backend {name!r}: choose one of {', '.join(BACKENDS)}")
