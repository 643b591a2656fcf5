"""Tasks on Ray: a local Ray with this machine's cores, or an existing cluster (``--ray [ADDRESS]``).

Ray is an optional extra (``pip install 'cnpc[ray]'``); without it, asking for it is one line.  A task
is a module-level function and its arguments, plain data, so it runs the same in a Ray worker as in
this process or a process-pool worker, and gives the same figures.
"""

from __future__ import annotations

import os
import socket
from collections.abc import Callable, Iterator
from typing import Any

from cnpc.errors import CnpcError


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


def ray_map(tasks: list[tuple[Callable[..., Any], tuple]], address: str | None) -> Iterator[Any]:
    """Each ``function(*args)`` of ``tasks`` as a Ray task (one CPU each); their results in the tasks' order.

    The results are yielded in order as they come, so a progress bar moves while later tasks run.
    """
    ray = start(address)
    remote: dict[Callable, Any] = {}
    refs = []
    for function, args in tasks:
        if function not in remote:
            remote[function] = ray.remote(num_cpus=1)(function)
        refs.append(remote[function].remote(*args))
    for ref in refs:
        yield ray.get(ref)
