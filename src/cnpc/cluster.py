"""Where many tasks run: a process pool on this machine (`pool_map`), or Ray (`ray_map`): a local Ray with
this machine's cores, or an existing cluster (``--ray [ADDRESS]``); `run_tasks` picks one.

Ray is an optional extra (``pip install 'cnpc[ray]'``); without it, asking for it is one line.  A task
is a module-level function and its arguments, plain data, so it runs the same in a Ray worker as in
this process or a process-pool worker, and gives the same figures.
"""

from __future__ import annotations

import multiprocessing
import os
import socket
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any

from cnpc.errors import CnpcError

Tasks = list[tuple[Callable[..., Any], tuple]]
"""Each task: a module-level function and its arguments."""


class ClusterError(CnpcError):
    """Ray is not installed, or its cluster cannot be reached."""


def _ray() -> Any:
    try:
        import ray
    except ImportError:
        raise ClusterError("--ray needs Ray, an optional extra: pip install 'cnpc[ray]'") from None
    return ray


def start(address: str | None) -> Any:
    """The ``ray`` module, connected: to ``address`` (``ray.init(address=...)``), or a local Ray with
    ``os.cpu_count()`` CPUs when None.  An existing connection is kept.

    Raises
    ------
    ClusterError
        Ray is missing, or the cluster at ``address`` cannot be reached.
    """
    ray = _ray()
    if ray.is_initialized():
        return ray
    if address and address not in ("auto", "local"):
        _probe(address)
    try:
        if address:
            ray.init(address=address, logging_level="ERROR", log_to_driver=False)
        else:
            ray.init(num_cpus=os.cpu_count() or 1, include_dashboard=False, logging_level="ERROR",
                     log_to_driver=False)  # fmt: skip
    except (ConnectionError, RuntimeError, ValueError) as exc:
        where = address or "a local Ray"
        raise ClusterError(f"--ray {where}: cannot start or reach it ({str(exc).splitlines()[0][:120]})") from None
    return ray


def _probe(address: str) -> None:
    """Refuse at once a ``HOST:PORT`` (or ``ray://HOST:PORT``) that nothing answers (Ray itself retries for
    minutes)."""
    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not host or not port.isdigit():
        raise ClusterError(f"--ray {address[:80]}: expected HOST:PORT, ray://HOST:PORT or auto")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=5).close()
    except (OSError, ValueError, OverflowError) as exc:
        raise ClusterError(f"--ray {address[:80]}: cannot reach it ({type(exc).__name__}: {exc})") from None


def run_tasks(tasks: Tasks, workers: int | None = None, ray: str | None = None) -> Iterator[tuple[int, Any]]:
    """``(index, function(*args))`` for each of ``tasks``: on Ray when ``ray`` is given (``""``: a local
    Ray), else in a process pool of ``workers`` (default: one a core)."""
    return ray_map(tasks, ray or None) if ray is not None else pool_map(tasks, workers)


def pool_map(tasks: Tasks, workers: int | None = None) -> Iterator[tuple[int, Any]]:
    """``(index, function(*args))`` for each of ``tasks``, as they finish, in a process pool of ``workers``
    (default: one a core), each worker a fresh process (``spawn``: JAX is not fork-safe)."""
    if not tasks:
        return
    workers = max(1, min(workers or os.cpu_count() or 1, len(tasks)))
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=_worker_start) as pool:
        futures = {pool.submit(function, *args): i for i, (function, args) in enumerate(tasks)}
        for future in as_completed(futures):
            yield futures[future], future.result()


def ray_map(tasks: Tasks, address: str | None) -> Iterator[tuple[int, Any]]:
    """``(index, function(*args))`` for each of ``tasks`` as a Ray task (one CPU each), in the tasks' order
    as they come, so a progress bar moves while later tasks run."""
    ray = start(address)
    task = ray.remote(num_cpus=1)(_ray_task)
    refs = [task.remote(function, *args) for function, args in tasks]
    for i, ref in enumerate(refs):
        yield i, ray.get(ref)


def _worker_start() -> None:
    """A worker's start: the compilation cache on disk if its parent had it (`cnpc._jax`)."""
    from cnpc._jax import inherit_compilation_cache  # JAX only in the worker

    inherit_compilation_cache()


def _ray_task(function: Callable[..., Any], *args: Any) -> Any:
    """One task in a Ray worker, started as a pool worker is."""
    _worker_start()
    return function(*args)
