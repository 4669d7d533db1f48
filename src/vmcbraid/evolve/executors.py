"""Where evaluations run: in this process, in a pool of processes, or on a Dask cluster.

Every executor maps :func:`~vmcbraid.evolve.problem.evaluate` over a generation's genomes
and returns the results in the order asked, so the search sees the same numbers whichever
executor ran them.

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
from collections.abc import Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Protocol

from .problem import FAILED, Evaluation, Problem, evaluate

Task = tuple[dict[str, float], int]
"""One evaluation: the searched parameters' values and the generation."""

MAX_DEATHS = 3


class Executor(Protocol):
    description: str
    workers: int

    def map(self, tasks: Sequence[Task]) -> list[Evaluation]: ...

    def close(self) -> None: ...


def available_cores() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


class SerialExecutor:
    """Evaluations one after the other in this process."""

    def __init__(self, problem: Problem) -> None:
        self.problem = problem
        self.workers = 1
        self.description = "this process"

    def map(self, tasks: Sequence[Task]) -> list[Evaluation]:
        return [evaluate(self.problem, v, g) for v, g in tasks]

    def close(self) -> None:
        return None


_PROBLEM: Problem | None = None


def _init_worker(problem: Problem) -> None:
    global _PROBLEM
    _PROBLEM = problem
    # Ctrl-C reaches the whole process group: the main process decides what to do
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _evaluate_in_worker(task: Task) -> Evaluation:
    assert _PROBLEM is not None
    return evaluate(_PROBLEM, task[0], task[1])


class PoolExecutor:
    """A pool of ``workers`` processes (forkserver start, so no thread of this process is
    forked); restarted when a worker dies, the lost evaluations redone.

    Attributes:
        restarts: how often the pool was started again after a worker died.
    """

    def __init__(self, problem: Problem, workers: int) -> None:
        self.problem = problem
        self.workers = workers
        self.description = f"{workers} worker processes"
        self.restarts = 0
        self._ctx = multiprocessing.get_context(
            "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn"
        )
        self._pool: ProcessPoolExecutor | None = None

    def _start(self) -> ProcessPoolExecutor:
        if self._pool is None:
            self._pool = ProcessPoolExecutor(
                self.workers, mp_context=self._ctx, initializer=_init_worker, initargs=(self.problem,)
            )
        return self._pool

    def pids(self) -> list[int]:
        """The worker processes' ids (empty before the first evaluation)."""
        procs = getattr(self._pool, "_processes", None) or {}
        return sorted(procs)

    def map(self, tasks: Sequence[Task]) -> list[Evaluation]:
        results: dict[int, Evaluation] = {}
        deaths = dict.fromkeys(range(len(tasks)), 0)
        while len(results) < len(tasks):
            todo = [i for i in range(len(tasks)) if i not in results]
            try:
                pool = self._start()
                futures: dict[Future[Evaluation], int] = {pool.submit(_evaluate_in_worker, tasks[i]): i for i in todo}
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
                            results[i] = Evaluation(FAILED, error=f"the evaluation's worker died {MAX_DEATHS} times")
        return [results[i] for i in range(len(tasks))]

    def _restart(self) -> None:
        self.restarts += 1
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
        self._pool = None

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None


def _evaluate_on_dask(problem: Problem, values: dict[str, float], generation: int) -> Evaluation:
    return evaluate(problem, values, generation)


class DaskExecutor:
    """Evaluations on an existing Dask distributed cluster (needs the ``[evolve]`` extra).

    Args:
        address: the scheduler, e.g. ``tcp://10.0.0.5:8786``; or an existing ``Client``.
    """

    def __init__(self, problem: Problem, address: Any, timeout: float = 10.0) -> None:
        # Dask (the evolve extra) only with a cluster
        from distributed import Client

        self.problem = problem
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

    def map(self, tasks: Sequence[Task]) -> list[Evaluation]:
        # Dask (the evolve extra) only with a cluster
        from distributed import KilledWorker

        futures = [self.client.submit(_evaluate_on_dask, self._problem, v, g, pure=False) for v, g in tasks]
        out = []
        for f in futures:
            try:
                out.append(f.result())
            except KilledWorker as exc:
                out.append(Evaluation(FAILED, error=f"Dask gave up on the evaluation: its workers kept dying ({exc})"))
        return out

    def close(self) -> None:
        if self._own:
            self.client.close()
