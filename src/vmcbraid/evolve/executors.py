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
import pickle
import signal
import socket
import struct
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, CancelledError, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Protocol

from ..model import ConfigError
from ..model.addresses import Address, parse_address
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


SCHEDULER_TIMEOUT = 10.0
"""Seconds for reaching a Dask scheduler: resolving its name, connecting, the handshake and
its answer to who it is, all in all (a trickle of bytes does not extend it)."""
MAX_SCHEDULER_REPLY = 4 * 1024 * 1024
"""Largest handshake or identity reply taken from a scheduler while it is checked (4 MiB)."""
PROGRESS_TIMEOUT = 600.0
"""Seconds a generation on a Dask cluster may go without any evaluation coming back."""


class _Reply:
    """Bounded reading of one Dask message from a socket before the scheduler is trusted."""

    def __init__(self, sock: socket.socket, timeout: float, where: str) -> None:
        self.sock, self.timeout, self.where = sock, timeout, where
        self.deadline = time.monotonic() + timeout

    def exactly(self, n: int, what: str) -> bytes:
        buf = bytearray()
        while len(buf) < n:
            left = self.deadline - time.monotonic()
            if left <= 0:
                raise self.fail(f"did not send {what} within {self.timeout:g} s (got {len(buf)} of {n} bytes)")
            self.sock.settimeout(left)
            try:
                chunk = self.sock.recv(min(n - len(buf), 65536))
            except TimeoutError:
                continue
            except OSError as exc:
                raise self.fail(f"the connection failed while waiting for {what} ({exc.strerror or exc})") from None
            if not chunk:
                raise self.fail(f"closed the connection before sending {what}")
            buf += chunk
        return bytes(buf)

    def message(self, what: str) -> Any:
        """One message: its size first (refused above :data:`MAX_SCHEDULER_REPLY`), its frames,
        the first frame decoded as plain msgpack (nothing is unpickled)."""
        import msgpack  # Dask's wire format: the evolve extra, only with --scheduler

        (size,) = struct.unpack("<Q", self.exactly(8, what))
        if size > MAX_SCHEDULER_REPLY:
            raise self.fail(f"announced {what} of {size} bytes; a Dask scheduler's is at most {MAX_SCHEDULER_REPLY}")
        body = self.exactly(size, what)
        try:
            (count,) = struct.unpack_from("<Q", body, 0)
            if not 1 <= count <= 1000:
                raise ValueError(f"{count} frames")
            lengths = struct.unpack_from(f"<{count}Q", body, 8)
            start = 8 + 8 * count
            if start + lengths[0] > len(body):
                raise ValueError("a frame beyond the message")
            return msgpack.unpackb(
                body[start : start + lengths[0]], raw=False, use_list=False, strict_map_key=False, timestamp=0
            )
        except (ValueError, struct.error, msgpack.ExtraData, msgpack.FormatError, msgpack.StackError) as exc:
            raise self.fail(f"sent {what} that is not a Dask message ({exc})") from None

    def send(self, msg: dict[str, Any]) -> None:
        import msgpack  # Dask's wire format: the evolve extra, only with --scheduler

        frame = msgpack.packb(msg, use_bin_type=True)
        body = struct.pack("<QQ", 1, len(frame)) + frame
        self.sock.settimeout(max(0.001, self.deadline - time.monotonic()))
        try:
            self.sock.sendall(struct.pack("<Q", len(body)) + body)
        except OSError as exc:
            raise self.fail(f"the connection failed while sending ({exc.strerror or exc})") from None

    def fail(self, message: str) -> ConfigError:
        return ConfigError(f"{self.where}: {message}; is it a Dask scheduler (`dask scheduler`)?", key="--scheduler")


def check_scheduler(address: str | Address, timeout: float = SCHEDULER_TIMEOUT) -> int:
    """Check that ``address`` is a Dask scheduler with workers, within ``timeout`` seconds in
    all, reading at most :data:`MAX_SCHEDULER_REPLY` bytes per reply and unpickling nothing;
    return its number of workers. Anything else (no such host, refused, silent, junk, too
    large, not a scheduler, no workers) is one :class:`ConfigError`."""
    addr = address if isinstance(address, Address) else _scheduler_address(address)
    where = f"the Dask scheduler at {addr}"
    deadline = time.monotonic() + timeout
    found: list[Any] = []

    def resolve() -> None:
        try:
            found.append(socket.getaddrinfo(addr.host, addr.port, type=socket.SOCK_STREAM))
        except OSError as exc:
            found.append(exc)

    t = threading.Thread(target=resolve, daemon=True, name="vmcbraid-resolve")
    t.start()
    t.join(timeout)
    if not found:
        raise ConfigError(f"{where}: its name did not resolve within {timeout:g} s", key="--scheduler")
    if isinstance(found[0], OSError):
        raise ConfigError(f"{where}: cannot resolve {addr.host} ({found[0]})", key="--scheduler")
    family, kind, proto, _, sockaddr = found[0][0]
    sock = socket.socket(family, kind, proto)
    try:
        sock.settimeout(max(0.001, deadline - time.monotonic()))
        try:
            sock.connect(sockaddr)
        except TimeoutError:
            raise ConfigError(f"{where}: no connection within {timeout:g} s", key="--scheduler") from None
        except OSError as exc:
            raise ConfigError(
                f"{where}: cannot connect ({exc.strerror or exc}); start one with `dask scheduler` and workers "
                "with `dask worker ADDRESS` (docs/evolve.md)",
                key="--scheduler",
            ) from None
        r = _Reply(sock, max(0.001, deadline - time.monotonic()), where)
        r.timeout = timeout
        hello = r.message("a handshake")
        if not isinstance(hello, dict) or "pickle-protocol" not in hello or "python" not in hello:
            raise r.fail("sent a handshake without Dask's keys")
        r.send({"compression": None, "python": tuple(sys.version_info)[:3], "pickle-protocol": pickle.HIGHEST_PROTOCOL})
        r.send({"op": "identity", "reply": True})
        ident = r.message("its identity")
        if not isinstance(ident, dict) or ident.get("type") != "Scheduler":
            kind_ = ident.get("type") if isinstance(ident, dict) else None
            raise r.fail(
                f"answered as {kind_!r}, not as a scheduler" if isinstance(kind_, str) else "did not say what it is"
            )
        workers = ident.get("workers")
        n = len(workers) if isinstance(workers, (dict, list, tuple)) else 0
        if n == 0:
            raise ConfigError(
                f"{where} has no workers; start some with `dask worker {addr}` (docs/evolve.md)", key="--scheduler"
            )
        return n
    finally:
        sock.close()


def _scheduler_address(text: str) -> Address:
    try:
        return parse_address(text, example="tcp://HOST:8786")
    except ConfigError as exc:
        raise ConfigError(exc.message, key="--scheduler") from None


class DaskExecutor:
    """Evaluations on an existing Dask distributed cluster (needs the ``[evolve]`` extra).

    The address is checked first (:func:`vmcbraid.model.addresses.parse_address`), then the
    scheduler itself (:func:`check_scheduler`), before Dask connects; a generation that gets no
    evaluation back for ``progress_timeout`` seconds, or loses the scheduler, is a
    :class:`ConfigError` (the generations saved before stay). Dask moves Python objects as
    pickles: use a cluster you run.

    Args:
        address: the scheduler, e.g. ``tcp://10.0.0.5:8786``; or an existing ``Client``.
        timeout: seconds to reach the scheduler (:data:`SCHEDULER_TIMEOUT`).
        progress_timeout: see :data:`PROGRESS_TIMEOUT`.
    """

    def __init__(
        self,
        problem: Any,
        address: Any,
        timeout: float = SCHEDULER_TIMEOUT,
        progress_timeout: float = PROGRESS_TIMEOUT,
        chunks_per_worker: int = CHUNKS_PER_WORKER,
        work: Work = evaluate_batch,
        failed: Failed = _failed_all,
    ) -> None:
        # Dask (the evolve extra) only with a cluster
        from distributed import Client

        self.problem = problem
        self.progress_timeout = progress_timeout
        self.chunks_per_worker = chunks_per_worker
        self.work, self.failed = work, failed
        self._own = not isinstance(address, Client)
        if self._own:
            addr = _scheduler_address(address)
            self.workers = check_scheduler(addr, timeout)
            try:
                self.client = Client(str(addr), timeout=timeout)
            except (OSError, TimeoutError) as exc:
                raise ConfigError(
                    f"the Dask scheduler at {addr}: Dask could not connect ({exc})", key="--scheduler"
                ) from None
        else:
            self.client = address
            self.workers = max(1, len(self.client.scheduler_info(n_workers=-1).get("workers", {})))
        self.address = self.client.scheduler.address
        try:
            self._problem = self.client.scatter(problem, broadcast=True, hash=False, timeout=timeout)
        except (OSError, TimeoutError) as exc:
            self.close()
            raise ConfigError(f"{self._where}: sending the problem failed ({exc})", key="--scheduler") from None
        self.description = f"Dask cluster {self.address} ({self.workers} workers)"

    @property
    def _where(self) -> str:
        return f"the Dask scheduler at {self.address}"

    def map(self, batch: Any) -> list[Any]:
        # Dask (the evolve extra) only with a cluster
        from distributed import KilledWorker
        from distributed import wait as dask_wait

        tasks = batch.split(self.workers * self.chunks_per_worker)
        futures = [self.client.submit(_evaluate_on_dask, self._problem, t, self.work, pure=False) for t in tasks]
        pending = set(futures)
        try:
            while pending:
                try:
                    _, pending = dask_wait(pending, timeout=self.progress_timeout, return_when="FIRST_COMPLETED")
                except TimeoutError:
                    raise ConfigError(
                        f"{self._where}: no evaluation came back for {self.progress_timeout:g} s (its workers are "
                        "gone or it stopped answering); the generations before are saved: run the same command "
                        "again to resume",
                        key="--scheduler",
                    ) from None
            out: list[Any] = []
            for t, f in zip(tasks, futures):
                try:
                    out.extend(f.result(timeout=self.progress_timeout))
                except KilledWorker as exc:
                    out.extend(self.failed(t, f"Dask gave up on the evaluation: its workers kept dying ({exc})"))
            return out
        except (OSError, TimeoutError, CancelledError) as exc:
            # the scheduler's connection lost (CommClosedError is an OSError), or every worker
            # gone with the problem they held (the evaluations are cancelled)
            reason = " ".join(str(exc).split())[:200]
            raise ConfigError(
                f"{self._where}: the evaluations were lost ({type(exc).__name__}: {reason}); the generations "
                "before are saved: run the same command again to resume",
                key="--scheduler",
            ) from None
        finally:
            for f in pending:
                f.cancel()

    def close(self) -> None:
        if self._own:
            self.client.close()
