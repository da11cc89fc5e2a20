"""Where many runs compute: this process, a pool of local processes, or a Dask cluster.

:func:`map_runs` is the machinery shared by :func:`flexarm.batch.batch` and
:func:`flexarm.estimators.score`. Three schedulers:

``"serial"``
    One item after the other in this process.
``"local"``
    This process and ``workers - 1`` worker processes of a
    :class:`concurrent.futures.ProcessPoolExecutor` (``workers`` defaults to the machine's
    cores). The first item runs here first, so that the compiled kernels are loaded; on Linux
    the workers are then forked from this process, starting with flexarm imported and its
    kernels in memory (a few ms) instead of importing flexarm afresh (~1 s
    of CPU each, on the very cores the study runs on). This process keeps computing beside the
    workers, taking single items from the end of the queue while they take chunks from its
    front, sized as they are taken, so no core waits and all finish within a run or two. A
    worker that dies is replaced and its chunks computed again. On Linux the workers end with
    this process, however it ends (even by SIGKILL).
an address (``"tcp://host:8786"``)
    A running Dask scheduler (``dask.distributed``). The first item runs here, the others on
    the cluster's workers; a cluster without workers for ``worker_timeout`` seconds, a lost
    scheduler or a task that kills every worker it runs on stop with a
    :class:`~flexarm.errors.ClusterError`.

Items go to the workers in chunks of up to :data:`RUNS_PER_TASK`, shrinking towards the end. The
function is sent with cloudpickle and unpickled inside each task, so that a module a worker
cannot import fails that task with a message naming the worker (instead of its connection).
The results are the same, bit for bit, whatever the scheduler: each item is computed by the
same function from the same inputs.
"""

from __future__ import annotations

import contextlib
import math
import multiprocessing
import numbers
import os
import signal
import sys
import time
import warnings
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, CancelledError, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any

import cloudpickle

from .errors import ClusterError, FlexarmError, StudyError, shown

__all__ = ["map_runs", "RUNS_PER_TASK", "WORKER_TIMEOUT", "IMPORT_HINT"]

#: Items per task (at most). A run takes tens of ms; the overhead per task (pickling, the
#: queues, Dask's scheduler) is a few ms, so tasks of several runs keep the workers busy. A
#: study killed mid-way loses at most the chunks in flight.
RUNS_PER_TASK = 8
#: Seconds a Dask cluster may have no worker before a batch stops (ClusterError).
WORKER_TIMEOUT = 60.0
#: Seconds between checks of a Dask cluster's workers while waiting for results.
_POLL = 1.0
#: Most processes of a local pool per core: more only share the same cores.
_MAX_WORKERS_PER_CORE = 4
#: Times a local pool may lose a worker process before the work stops (a run that kills its
#: process, e.g. by exhausting the memory, would otherwise be retried for ever).
_MAX_POOL_BREAKS = 3
#: What a ``TypeError`` of ``distributed.Client`` means, by protocol of the address.
_PROTOCOL_HINTS = {
    "tls": "a tls:// address needs TLS certificates in Dask's configuration (distributed.comm.tls: "
           "ca-file, client.cert, client.key; docs.dask.org, 'TLS/SSL')",
    "ucx": "this installation of distributed cannot connect over UCX (it needs the distributed-ucxx "
           "package); give the scheduler's tcp:// address",
}
#: How to make a module importable on workers (part of the messages that say it is not).
IMPORT_HINT = (
    "make the module importable there: local workers import from the client's current "
    "directory; on a remote Dask cluster install it on the workers, or send the file with "
    "distributed.Client.upload_file"
)


def map_runs(
    fn: Callable[[Any], Any],
    items: Sequence[Any],
    *,
    scheduler: str = "local",
    workers: int | None = None,
    worker_timeout: float = WORKER_TIMEOUT,
    error: type[FlexarmError] = StudyError,
) -> Iterator[Any]:
    """``fn(item)`` for every item, in order of completion, on the chosen scheduler.

    Parameters
    ----------
    fn : callable
        A function of one item; for other processes it must pickle (cloudpickle): a
        module-level function or a ``functools.partial`` of one, importable where it runs.
    items : sequence
        The items.
    scheduler : {"serial", "local"} or address
        See the module's description.
    workers : int, optional
        Processes of the local pool, this one included (default: the machine's cores).
    worker_timeout : float
        Seconds a Dask cluster may have no worker before a ClusterError.
    error : FlexarmError subclass
        The error raised when ``fn`` cannot be sent to, or loaded on, a worker.

    Raises
    ------
    StudyError
        A bad scheduler, worker count or timeout, or a Dask scheduler that cannot be reached.
    error
        ``fn`` cannot be pickled, or a worker cannot import its module.
    ClusterError
        Workers that keep dying; a Dask cluster without workers, or its scheduler lost.
    """
    with Runner(scheduler, workers, worker_timeout, error) as runner:
        yield from runner.map(fn, items)


class Runner:
    """A scheduler of :func:`map_runs`, as a context: entered, it connects to a Dask scheduler
    (so that an unreachable one is known before any work); left, it closes everything."""

    def __init__(self, scheduler: str, workers: int | None, worker_timeout: float,
                 error: type[FlexarmError] = StudyError) -> None:
        if not isinstance(scheduler, str) or not scheduler:
            raise StudyError(f"scheduler = {shown(scheduler)}: must be 'serial', 'local' or an address")
        if scheduler not in ("serial", "local") and ":" not in scheduler:
            raise StudyError(f"scheduler {shown(scheduler)}: accepted: serial, local or the address of a Dask "
                             "scheduler such as tcp://host:8786")
        if workers is not None:
            most = _MAX_WORKERS_PER_CORE * (os.cpu_count() or 1)
            if isinstance(workers, bool) or not isinstance(workers, int) or not 1 <= workers <= most:
                raise StudyError(f"workers = {shown(workers)}: must be an integer in [1, {most}] "
                                 f"({_MAX_WORKERS_PER_CORE} per core)")
        if isinstance(worker_timeout, bool) or not isinstance(worker_timeout, numbers.Real) \
                or not 0 < worker_timeout < math.inf:
            raise StudyError(f"worker_timeout = {shown(worker_timeout)}: must be a finite number of seconds > 0")
        self.scheduler, self.workers, self.worker_timeout, self.error = scheduler, workers, worker_timeout, error
        self.client: Any = None

    def __enter__(self) -> Runner:
        if self.scheduler not in ("serial", "local"):
            from distributed import Client

            try:
                self.client = Client(self.scheduler, timeout="10s")
            except (OSError, TimeoutError, ValueError) as exc:
                raise StudyError(f"cannot reach the Dask scheduler at {shown(self.scheduler)}: {exc}") from None
            except TypeError as exc:  # Dask cannot make a connection of the address's protocol
                protocol = self.scheduler.partition("://")[0]
                raise StudyError(f"cannot connect to the Dask scheduler at {shown(self.scheduler)}: "
                                 f"{_PROTOCOL_HINTS.get(protocol, exc)}") from None
        return self

    def __exit__(self, *exc: object) -> None:
        if self.client is not None:
            with contextlib.suppress(Exception):
                self.client.close()
            self.client = None

    def map(self, fn: Callable[[Any], Any], items: Sequence[Any]) -> Iterator[Any]:
        if not callable(fn):
            raise StudyError(f"fn = {shown(fn)}: must be a function of one item")
        try:
            items = list(items)
        except TypeError:
            raise StudyError(f"items = {shown(items)}: must be a sequence") from None
        processes = self.workers or os.cpu_count() or 1
        if not items or self.scheduler == "serial" or (self.scheduler == "local" and processes == 1):
            for item in items:
                yield fn(item)
            return
        yield fn(items[0])  # here first: the kernels are loaded (and in the disk cache) before the workers start
        rest = items[1:]
        if not rest:
            return
        try:
            payload = cloudpickle.dumps(fn)
        except Exception as exc:
            raise self.error(f"cannot send {shown(fn)} to worker processes ({type(exc).__name__}: {exc}); "
                             "give a module-level function") from None
        if self.scheduler == "local":
            yield from _LocalPool(processes - 1, self.error).map(fn, payload, rest)
        else:
            yield from self._map_dask(payload, rest)

    # -- a Dask cluster ---------------------------------------------------------------------

    def _map_dask(self, payload: bytes, items: list[Any]) -> Iterator[Any]:
        try:
            slots = max(1, sum(self.client.nthreads().values()))
            futures = [self.client.submit(run_chunk, payload, self.error, c, pure=False)
                       for c in _chunks(items, slots)]
        except OSError:  # distributed's CommClosedError: the scheduler went away since it was reached
            raise self._lost() from None
        for fut in self._completed(futures):
            yield from self._result(fut)

    def _completed(self, futures: list[Any]) -> Iterator[Any]:
        """The futures as they finish; a ClusterError when no worker is left for too long."""
        from distributed import wait as dask_wait

        pending = set(futures)
        alone_since: float | None = None
        while pending:
            try:
                done, pending = dask_wait(pending, timeout=_POLL, return_when="FIRST_COMPLETED")
            except TimeoutError:
                done = set()
            except CancelledError:
                raise self._lost() from None
            yield from done
            if done:
                alone_since = None
                continue
            try:
                n_workers = len(self.client.nthreads())
            except Exception:  # the scheduler went away while asking
                raise self._lost() from None
            if n_workers:
                alone_since = None
            elif alone_since is None:
                alone_since = time.monotonic()
            elif time.monotonic() - alone_since > self.worker_timeout:
                raise ClusterError(
                    f"the Dask cluster {shown(self.scheduler)} has had no worker for {self.worker_timeout:g} s; "
                    "the finished runs are recorded: start workers and run the same command again"
                )

    def _lost(self) -> ClusterError:
        return ClusterError(f"lost the connection to the Dask scheduler {shown(self.scheduler)}; "
                            "the finished runs are recorded: run the same command again")

    def _result(self, fut: Any) -> list[Any]:
        from distributed import KilledWorker

        try:
            return fut.result()
        except KilledWorker as exc:
            raise ClusterError(
                f"a task killed every Dask worker it ran on ({exc}); a crash or the workers' memory "
                "limit; the finished runs are recorded"
            ) from None
        except CancelledError:
            raise self._lost() from None


class _LocalPool:
    """``n`` worker processes beside this one, sharing one queue of chunks with it."""

    def __init__(self, n: int, error: type[FlexarmError]) -> None:
        self.n, self.error = n, error
        self.context = multiprocessing.get_context("fork" if sys.platform.startswith("linux") else "spawn")
        self.pool: ProcessPoolExecutor | None = None

    def _restart(self) -> None:
        if self.pool is not None:
            _stop(self.pool, kill=True)
        with warnings.catch_warnings():
            # Python >= 3.12 warns of fork() in a process with threads (a progress bar's monitor):
            # none of them holds a lock the workers need; they only run run_chunk.
            warnings.filterwarnings("ignore", message=".*fork.*", category=DeprecationWarning)
            self.pool = ProcessPoolExecutor(self.n, mp_context=self.context, initializer=_worker_init,
                                            initargs=(os.getcwd(), os.getpid()))

    def map(self, fn: Callable[[Any], Any], payload: bytes, items: list[Any]) -> Iterator[Any]:
        self._restart()
        try:
            yield from self._share(fn, payload, deque(items))
        except BaseException:  # an error, Ctrl-C, or the consumer gone: stop the workers now
            _stop(self.pool, kill=True)
            raise
        _stop(self.pool, kill=False)

    def _share(self, fn: Callable[[Any], Any], payload: bytes, items: deque) -> Iterator[Any]:
        """The workers take chunks from the front of ``items``, each sized when it is taken
        (:func:`_chunk_size` of what is left), so that the last are single items; this process
        takes single items from the back, looking after the workers between them. Each worker
        holds at most two chunks (one running, one queued), so that none waits for this process
        and, when the items run out, what the workers still hold is a run or two."""
        pending: dict[Future, list[Any]] = {}
        breaks = 0
        while items or pending:
            broken = False
            while items and len(pending) < 2 * self.n and not broken:
                chunk = [items.popleft() for _ in range(_chunk_size(len(items), self.n + 1))]
                try:
                    pending[self.pool.submit(run_chunk, payload, self.error, chunk)] = chunk
                except BrokenProcessPool:
                    items.extendleft(reversed(chunk))
                    broken = True
            for fut in [f for f in pending if f.done()]:
                chunk = pending.pop(fut)
                try:
                    yield from fut.result()
                except BrokenProcessPool:
                    items.extendleft(reversed(chunk))
                    broken = True
            if broken:  # a worker died: its chunks, and all pending, computed again by a new pool
                breaks += 1
                if breaks > _MAX_POOL_BREAKS:
                    raise ClusterError(f"local worker processes died {breaks} times (killed, or out of "
                                       "memory); the finished runs are recorded")
                for chunk in reversed(list(pending.values())):
                    items.extendleft(reversed(chunk))
                pending.clear()
                self._restart()
            elif items:  # this process's share: one item from the back
                yield fn(items.pop())
            elif pending:
                wait(pending, return_when=FIRST_COMPLETED)


def _worker_init(directory: str, parent: int) -> None:
    """A local worker process: Ctrl-C is the client's to handle (it stops the workers);
    SIGTERM and SIGHUP end the worker; it ends with the client ``parent``, however that ends
    (:func:`_end_with_parent`); the client's current directory first on sys.path (as
    ``python -m`` has it), so that users' modules there are found by spawned workers too."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGHUP, signal.SIG_DFL)
    _end_with_parent(parent)
    if directory not in sys.path:
        sys.path.insert(0, directory)


#: ``prctl`` option of Linux: the signal a process gets when its parent ends (<linux/prctl.h>).
_PR_SET_PDEATHSIG = 1


def _end_with_parent(parent: int) -> None:
    """On Linux, have the kernel kill this process when its parent (the client, pid ``parent``)
    ends, even by SIGKILL, which leaves it no chance to stop its workers: a worker would
    otherwise wait on its task queue for ever. A parent gone before that (its pid no longer
    this process's parent), this process ends at once. (The signal comes when the parent's
    thread that started the pool ends: the one iterating :func:`map_runs`.) Elsewhere nothing."""
    if not sys.platform.startswith("linux"):
        return
    import ctypes

    ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL))
    if os.getppid() != parent:
        os._exit(1)


def _stop(pool: ProcessPoolExecutor, *, kill: bool) -> None:
    """Shut a pool down: when done, let its idle workers leave; else cancel what is queued and
    kill the workers (a chunk in flight takes up to a second)."""
    if kill:
        processes = list(getattr(pool, "_processes", None) or {})  # pids; no public way before 3.14
        pool.shutdown(wait=False, cancel_futures=True)
        for pid in processes:
            with contextlib.suppress(OSError):
                os.kill(pid, signal.SIGKILL)
    pool.shutdown(wait=True)


def _chunk_size(remaining: int, slots: int) -> int:
    """Items of the next task when ``remaining`` are left for ``slots`` processes: a quarter
    of each one's share (guided self-scheduling), at most :data:`RUNS_PER_TASK`, at least 1,
    so that tasks shrink towards the end and the processes finish together."""
    return max(1, min(RUNS_PER_TASK, remaining // (4 * slots)))


def _chunks(items: list[Any], slots: int) -> list[list[Any]]:
    """``items`` cut into tasks of :func:`_chunk_size` (for a Dask cluster, which takes them all
    at once)."""
    chunks, i = [], 0
    while i < len(items):
        size = _chunk_size(len(items) - i, slots)
        chunks.append(items[i : i + size])
        i += size
    return chunks


def run_chunk(payload: bytes, error: type[FlexarmError], items: list[Any]) -> list[Any]:
    """One task: the function (sent as cloudpickle bytes) over a chunk of items.

    The function is unpickled here, inside the task, so that a module the worker cannot import
    fails this task with a message, rather than a Dask worker's connection to its scheduler
    (which would leave the batch waiting forever).
    """
    try:
        fn = cloudpickle.loads(payload)
    except Exception as exc:  # ModuleNotFoundError, or AttributeError of a renamed function
        raise error(f"on {worker_name()}: cannot load the function to run "
                    f"({type(exc).__name__}: {exc}); {IMPORT_HINT}") from None
    return [fn(item) for item in items]


def worker_name() -> str | None:
    """``"Dask worker ADDRESS"`` on a Dask worker, ``"worker process PID"`` in a local pool
    worker, None elsewhere."""
    distributed = sys.modules.get("distributed")  # imported on every Dask worker
    if distributed is not None:
        with contextlib.suppress(ValueError):
            return f"Dask worker {distributed.get_worker().address}"
    if multiprocessing.parent_process() is not None:
        return f"worker process {os.getpid()}"
    return None
