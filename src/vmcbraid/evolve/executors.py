"""Where evaluations run: in this process, in a pool of processes, or on a Dask cluster.

Every executor evaluates a :class:`~vmcbraid.evolve.problem.Batch` (a generation's genomes,
each in the same rooms) and returns the results in the order asked, so the search sees the
same numbers whichever executor ran them. A pool or a cluster does not get one task per
genome: the batch is cut into about ``chunks_per_worker`` tasks per worker, each a batch of
its own that one call of :func:`~vmcbraid.evolve.problem.evaluate_batch` grows, so sending a
task and its results costs little beside the growths it carries (the problem itself is sent
once per worker).

* :class:`SerialExecutor` — in this process (``--workers 1``).
* :class:`PoolExecutor` — a pool of worker processes on this machine (``--workers N``, the
  default with N = the cores this process may use). A worker that dies (killed, out of
  memory) breaks the pool: the pool is started again and the evaluations that had not come
  back are redone; an evaluation that kills workers three times counts as failed.
* :class:`DaskExecutor` — an existing Dask distributed cluster (``--scheduler tcp://HOST:8786``).
  Dask itself redoes the tasks of a worker that dies.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Protocol

from .problem import FAILED, Batch, Evaluation, evaluate_batch

MAX_DEATHS = 3
CHUNKS_PER_WORKER = 2
"""Tasks per worker a batch is cut into: more balance the workers' loads at the end of a
batch, fewer cost less to send."""


class Executor(Protocol):
    """Where batches of evaluations run."""

    description: str
    workers: int

    def map(self, batch: Batch) -> list[Evaluation]:
        """Every genome of ``batch`` in its rooms, in order."""
        ...

    def close(self) -> None:
        """Stop the workers (a Dask cluster that was handed in stays)."""
        ...


def _failed_all(batch: Batch, error: str) -> list[Evaluation]:
    return [Evaluation(FAILED, error=error) for _ in batch.genomes]


Work = Callable[[Any, Any], list[Any]]
"""What a worker runs per task: ``work(problem, part) -> results`` (default
:func:`~vmcbraid.evolve.problem.evaluate_batch`). A part is what ``batch.split(n)`` gives."""
Failed = Callable[[Any, str], list[Any]]
"""The results of a part whose worker kept dying: ``failed(part, reason)``."""


def available_cores() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


class SerialExecutor:
    """Evaluations one after the other in this process."""

    def __init__(self, problem: Any, work: Work = evaluate_batch) -> None:
        self.problem = problem
        self.work = work
        self.workers = 1
        self.description = "this process"

    def map(self, batch: Any) -> list[Any]:
        return self.work(self.problem, batch)

    def close(self) -> None:
        return None


_PROBLEM: Any = None
_WORK: Work = evaluate_batch


def _init_worker(problem: Any, work: Work = evaluate_batch) -> None:
    global _PROBLEM, _WORK
    _PROBLEM, _WORK = problem, work
    # Ctrl-C reaches the whole process group: the main process decides what to do
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _evaluate_in_worker(batch: Any) -> list[Any]:
    assert _PROBLEM is not None
    return _WORK(_PROBLEM, batch)


class PoolExecutor:
    """A pool of ``workers`` processes (forkserver start, so no thread of this process is
    forked); restarted when a worker dies, the lost evaluations redone.

    Attributes:
        restarts: how often the pool was started again after a worker died.
    """

    def __init__(
        self,
        problem: Any,
        workers: int,
        chunks_per_worker: int = CHUNKS_PER_WORKER,
        work: Work = evaluate_batch,
        failed: Failed = _failed_all,
    ) -> None:
        self.problem = problem
        self.workers = workers
        self.chunks_per_worker = chunks_per_worker
        self.work, self.failed = work, failed
        self.description = f"{workers} worker processes"
        self.restarts = 0
        self._ctx = multiprocessing.get_context(
            "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn"
        )
        self._pool: ProcessPoolExecutor | None = None

    def _start(self) -> ProcessPoolExecutor:
        if self._pool is None:
            self._pool = ProcessPoolExecutor(
                self.workers, mp_context=self._ctx, initializer=_init_worker, initargs=(self.problem, self.work)
            )
        return self._pool

    def pids(self) -> list[int]:
        """The worker processes' ids (empty before the first evaluation)."""
        procs = getattr(self._pool, "_processes", None) or {}
        return sorted(procs)

    def map(self, batch: Any) -> list[Any]:
        tasks = batch.split(self.workers * self.chunks_per_worker)
        results: dict[int, list[Any]] = {}
        deaths = dict.fromkeys(range(len(tasks)), 0)
        while len(results) < len(tasks):
            todo = [i for i in range(len(tasks)) if i not in results]
            try:
                pool = self._start()
                futures: dict[Future[list[Any]], int] = {pool.submit(_evaluate_in_worker, tasks[i]): i for i in todo}
                pending = set(futures)
                while pending:
                    done, pending = wait(pending, return_when=FIRST_COMPLETED)
                    for f in done:
                        results[futures[f]] = f.result()
            except BrokenProcessPool:
                self._restart()
                for i in todo:
                    if i not in results:
                        deaths[i] += 1
                        if deaths[i] >= MAX_DEATHS:
                            results[i] = self.failed(tasks[i], f"the evaluation's worker died {MAX_DEATHS} times")
        return [e for i in range(len(tasks)) for e in results[i]]

    def _restart(self) -> None:
        self.restarts += 1
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
        self._pool = None

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None


def _evaluate_on_dask(problem: Any, batch: Any, work: Work = evaluate_batch) -> list[Any]:
    return work(problem, batch)


class DaskExecutor:
    """Evaluations on an existing Dask distributed cluster (needs the ``[evolve]`` extra).

    Args:
        address: the scheduler, e.g. ``tcp://10.0.0.5:8786``; or an existing ``Client``.
    """

    def __init__(
        self,
        problem: Any,
        address: Any,
        timeout: float = 10.0,
        chunks_per_worker: int = CHUNKS_PER_WORKER,
        work: Work = evaluate_batch,
        failed: Failed = _failed_all,
    ) -> None:
        # Dask (the evolve extra) only with a cluster
        from distributed import Client

        self.problem = problem
        self.chunks_per_worker = chunks_per_worker
        self.work, self.failed = work, failed
        self._own = not isinstance(address, Client)
        try:
            self.client = Client(address, timeout=timeout) if self._own else address
        except OSError as exc:
            from ..model import ConfigError

            raise ConfigError(
                f"cannot reach the Dask scheduler at {address} ({exc}); start one with "
                "`dask scheduler` and workers with `dask worker ADDRESS` (docs/evolve.md)",
                key="--scheduler",
            ) from None
        self.address = self.client.scheduler.address
        self._problem = self.client.scatter(problem, broadcast=True, hash=False)
        self.workers = max(1, len(self.client.scheduler_info(n_workers=-1).get("workers", {})))
        self.description = f"Dask cluster {self.address} ({self.workers} workers)"

    def map(self, batch: Any) -> list[Any]:
        # Dask (the evolve extra) only with a cluster
        from distributed import KilledWorker

        tasks = batch.split(self.workers * self.chunks_per_worker)
        futures = [self.client.submit(_evaluate_on_dask, self._problem, t, self.work, pure=False) for t in tasks]
        out: list[Any] = []
        for t, f in zip(tasks, futures):
            try:
                out.extend(f.result())
            except KilledWorker as exc:
                out.extend(self.failed(t, f"Dask gave up on the evaluation: its workers kept dying ({exc})"))
        return out

    def close(self) -> None:
        if self._own:
            self.client.close()
