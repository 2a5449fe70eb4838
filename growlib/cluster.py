"""Dask, set up in one place: the local cluster of single-thread worker processes (or a running scheduler's),
the executors that the HPO submits trials to, and the client of a task that itself submits tasks (a trial's
PPO seeds). A cluster of any kind (e.g. dask-jobqueue's ``SLURMCluster``) is reached by its scheduler address.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from concurrent.futures import Future
from contextlib import contextmanager, nullcontext
from typing import Any


def local_cluster(n_workers: int, processes: bool = True) -> Any:
    """A ``distributed.LocalCluster`` of `n_workers` single-thread workers (processes, or threads of this one) with
    no dashboard; its scheduler's HTTP server (health and metrics routes, which ``distributed`` starts even without
    a dashboard) listens on a free port, so that two clusters on one machine do not contend for 8787."""
    from distributed import LocalCluster

    return LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=processes, dashboard_address=None,
                        scheduler_kwargs={"dashboard_address": ":0"})


@contextmanager
def dask_client(n_workers: int, client: Any | str | None = None, processes: bool = True) -> Iterator[Any]:
    """A ``distributed.Client``: `client` itself, a client of the scheduler at address `client`, or of a fresh
    :func:`local_cluster` of `n_workers` workers (processes, or with `processes` False threads of this one: seconds
    faster to start, for tests); what is opened here is closed on exit."""
    from distributed import Client

    own: list[Any] = []
    if client is None:
        cluster = local_cluster(n_workers, processes)
        client = Client(cluster)
        own = [client, cluster]
    elif isinstance(client, str):
        client = Client(client)
        own = [client]
    try:
        yield client
    finally:
        for obj in own:
            obj.close()


def dask_client_or_none(parallel: bool, n_workers: int, client: Any | str | None = None) -> Any:
    """:func:`dask_client` when `parallel`, else a context of None (run in this process)."""
    return dask_client(n_workers, client) if parallel else nullcontext()


def n_workers_of(client: Any, at_least: int = 1) -> int:
    """Workers the cluster of `client` has now (at least `at_least`: an adaptive cluster may still be starting)."""
    return max(at_least, len(client.scheduler_info().get("workers", {})))


class SerialExecutor:
    """Runs each call in this process, at submission."""

    def submit(self, fn: Callable[..., Any], *args: Any) -> Future:
        """Call ``fn(*args)`` now; its (finished) future."""
        fut: Future = Future()
        fut.set_result(fn(*args))
        return fut

    def wait_first(self, futures: list[Any]) -> list[Any]:
        """The finished ones of `futures` (all of them: they finished at submission)."""
        return [f for f in futures if f.done()]


class DaskExecutor:
    """Runs calls as tasks of a Dask client's cluster."""

    def __init__(self, client: Any) -> None:
        self.client = client

    def submit(self, fn: Callable[..., Any], *args: Any) -> Any:
        """Submit ``fn(*args)`` as an impure task (every call runs, none is deduplicated)."""
        return self.client.submit(fn, *args, pure=False)

    def wait_first(self, futures: list[Any]) -> list[Any]:
        """Block until at least one of `futures` is done; the done ones."""
        from distributed import wait

        done, _ = wait(futures, return_when="FIRST_COMPLETED")
        return list(done)


def worker_client() -> Any | None:
    """``distributed.worker_client()`` when this runs inside a Dask worker's task (its tasks can then submit
    tasks and secede from their slot while they wait), else None."""
    try:
        from distributed import get_worker
        from distributed import worker_client as client
    except ImportError:
        return None
    try:
        get_worker()
    except ValueError:  # not on a worker
        return None
    return client()
