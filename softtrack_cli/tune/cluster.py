"""Where the search's tasks run: in this process, on a local Dask cluster, or on an existing one.

A runner has three verbs: :meth:`put` (the problem, once), :meth:`submit` (a task, whose
arguments may be earlier tasks' handles) and :meth:`gather` (the results, in the order asked).
The search never sees which runner it has, and every task is a pure function of its
arguments, so the results do not depend on the runner or on the number of workers.

On Dask (``dask.distributed``): a worker that dies loses nothing. The scheduler keeps every
task's recipe (the problem too is a task, not scattered data), so the tasks that were running
or stored on the lost worker are run again elsewhere (the scheduler's ``allowed-failures``, 3 by
default, bounds how often one task may take a worker down with it). A local cluster's worker
processes are the command's children: :func:`open_runner` closes the cluster when the search
ends, fails or is interrupted, so no worker outlives the command. Each worker runs one task at
a time with BLAS on one thread (softtrack_cli/threads.py): the workers are the parallelism.
"""

from __future__ import annotations

import contextlib
import logging
import os
from typing import Any, Callable, Iterator, Sequence

from ..errors import ParameterError

#: Environment variables through which ``softtrack tune --workers/--scheduler`` reach the stage
#: (also when it runs in a process of ``run --jobs``). Not part of any provenance: the results
#: do not depend on them.
WORKERS_VARIABLE = "SOFTTRACK_TUNE_WORKERS"
SCHEDULER_VARIABLE = "SOFTTRACK_TUNE_SCHEDULER"


def default_workers() -> int:
    """Local workers by default: one per core this process may use (two on these machines)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def requested() -> tuple[int, str | None]:
    """The workers and scheduler asked for through the environment (:data:`WORKERS_VARIABLE`).

    Raises
    ------
    ParameterError
        ``workers``: a count that is not an integer ≥ 0.
    """
    text = os.environ.get(WORKERS_VARIABLE, "").strip()
    scheduler = os.environ.get(SCHEDULER_VARIABLE, "").strip() or None
    if not text:
        return default_workers(), scheduler
    try:
        workers = int(text)
    except ValueError:
        raise ParameterError("workers", f"must be an integer ≥ 0, got {text!r}") from None
    if workers < 0:
        raise ParameterError("workers", f"must be an integer ≥ 0, got {workers}")
    return workers, scheduler


class _Done:
    """A computed value (the serial runner's handle)."""

    def __init__(self, value: Any) -> None:
        self.value = value

    def result(self) -> Any:
        return self.value


class SerialRunner:
    """Every task at once, in this process (``--workers 0``)."""

    description = "in this process"

    def put(self, value: Any) -> _Done:
        return _Done(value)

    def submit(self, fn: Callable, *args: Any) -> _Done:
        return _Done(fn(*(a.value if isinstance(a, _Done) else a for a in args)))

    def gather(self, handles: Sequence[_Done], on_result: Callable[[int, int], None] | None = None) -> list:
        if on_result is not None:
            for i in range(len(handles)):
                on_result(i + 1, len(handles))
        return [h.value for h in handles]


def _hold(value: Any) -> Any:
    """The identity, as a task: the problem travels as a recipe the scheduler can rerun."""
    return value


class DaskRunner:
    """Tasks on a ``dask.distributed`` client (module docstring)."""

    def __init__(self, client: Any, description: str) -> None:
        self.client = client
        self.description = description

    def put(self, value: Any) -> Any:
        return self.client.submit(_hold, value, pure=False)

    def submit(self, fn: Callable, *args: Any) -> Any:
        return self.client.submit(fn, *args, pure=False)

    def gather(self, handles: Sequence[Any], on_result: Callable[[int, int], None] | None = None) -> list:
        from distributed import as_completed

        done = 0
        for _ in as_completed(list(handles)):
            done += 1
            if on_result is not None:
                on_result(done, len(handles))
        return [h.result() for h in handles]


def _quiet_dask() -> None:
    """Dask's own log lines (a worker restarted, a task rescheduled) are not the user's."""
    for name in ("distributed", "distributed.nanny", "distributed.scheduler", "distributed.worker",
                 "distributed.core", "distributed.client"):
        logging.getLogger(name).setLevel(logging.CRITICAL)


@contextlib.contextmanager
def open_runner(workers: int, scheduler: str | None = None) -> Iterator[Any]:
    """A runner for the search, closed (with its cluster) however the block ends.

    Parameters
    ----------
    workers : int ≥ 0
        Local worker processes (one thread each); 0: no cluster, every task in this process.
        Ignored with ``scheduler``.
    scheduler : str or None
        Address of a running Dask scheduler (``tcp://host:8786``) whose workers take the tasks.

    Raises
    ------
    ParameterError
        ``scheduler``: an address that cannot be reached.
    """
    if scheduler is None and workers == 0:
        yield SerialRunner()
        return
    from distributed import Client, LocalCluster

    from ..threads import BLAS_THREAD_VARIABLES, DEFAULT_BLAS_THREADS

    _quiet_dask()
    cluster = client = None
    try:
        if scheduler is not None:
            try:
                client = Client(scheduler, timeout="20s")
            except (OSError, TimeoutError) as exc:
                raise ParameterError("scheduler", f"{scheduler}: cannot reach the Dask scheduler ({exc})") from None
            n = len(client.scheduler_info().get("workers", {}))
            description = f"the Dask scheduler at {scheduler} ({n} worker{'' if n == 1 else 's'})"
        else:
            env = {v: os.environ.get(v) or str(DEFAULT_BLAS_THREADS) for v in BLAS_THREAD_VARIABLES}
            # on the loopback only; the scheduler's HTTP server on a free port (never a fixed one
            # that another cluster on this machine may hold)
            cluster = LocalCluster(n_workers=int(workers), threads_per_worker=1, processes=True,
                                   host="127.0.0.1", dashboard_address="127.0.0.1:0",
                                   silence_logs=logging.CRITICAL, env=env)
            client = Client(cluster)
            description = f"a local Dask cluster of {workers} worker process{'es' if workers > 1 else ''}"
        yield DaskRunner(client, description)
    finally:
        if client is not None:
            with contextlib.suppress(Exception):
                client.close()
        if cluster is not None:
            with contextlib.suppress(Exception):
                cluster.close()
