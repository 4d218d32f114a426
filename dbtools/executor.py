"""One executor interface for the work that grows with the data.

Feature and signature extraction over many frames, database queries and bench
runs call ``executor.map(fn, items)``; the same code then runs

- serially (``workers=1``, the reference),
- on a local process pool (default: one worker per core, with OpenCV, BLAS and
  numba pinned to one thread per worker so that workers do not fight), or
- on a Dask distributed cluster (``scheduler="tcp://host:8786"``, or
  ``scheduler="local:N"`` for an in-process test cluster of N workers).

``fn`` must be a module-level function (picklable); ``shared`` objects (a
fitted recognizer, a codebook) are sent to each worker once, not per item.
Database samples travel as (database folder, id): workers read rows and frames
from the folder themselves (a shared file system on a cluster).
Results come back in input order whatever the backend.

``submit(fn, *args)`` runs one independent job (a report figure) on a worker and returns
something with ``.result()``; the serial executor runs it at once.  Maps and jobs may be
issued from several client threads at once (the harness fits methods side by side).

Every parallel executor counts what its workers spent (:attr:`Executor.stats`): tasks, the
CPU seconds of each task measured in the worker (``time.thread_time``: the task's own
thread), the sum per worker process and, per map, the busiest worker's CPU (the map's
critical path if every worker had a core of its own).  ``bench/bench_scaleout.py`` sets these
beside the wall time, so that a machine without free cores reads as such.  The serial
executor counts its maps and jobs the same way (CPU of the calling thread), so the workers'
task CPU can be set against the serial CPU of the same work.
"""

from __future__ import annotations

import os
import threading
import time
from abc import ABC, abstractmethod
from typing import Any, Callable, Sequence

from dbtools.errors import UserError

_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")


def pin_threads() -> None:
    """Limit this process to one compute thread per library (called in every worker)."""
    for v in _THREAD_VARS:
        os.environ[v] = "1"
    try:
        import cv2

        cv2.setNumThreads(1)
    except ImportError:  # pragma: no cover - opencv is a dependency
        pass
    try:
        from threadpoolctl import threadpool_limits

        threadpool_limits(1)
    except ImportError:  # pragma: no cover - threadpoolctl comes with scikit-learn
        pass
    try:
        import numba

        numba.set_num_threads(1)
    except (ImportError, ValueError):  # pragma: no cover
        pass


class SampleRef(tuple):
    """(database folder, sample id): what travels to a worker instead of a database sample.

    The worker opens the database folder itself (a shared file system on a cluster) and
    reads the sample's row and frames from there, so tasks carry a path and an id."""

    __slots__ = ()


#: per worker process: database folder -> (poses file mtime, id -> (row, pose, positions))
_OPENED: dict[str, tuple[int, dict[str, tuple]]] = {}


def _to_ref(item: Any) -> Any:
    from dbtools.database import Sample

    # exactly a stored sample; a perturbed copy (same class, frames replaced in memory, marked
    # by its ``perturbation``) travels whole, or the worker would read the unperturbed files
    if type(item) is Sample and getattr(item, "perturbation", None) is None:
        return SampleRef((str(item._root), item.id))
    return item


def _open_rows(root: str) -> dict[str, tuple]:
    """id -> (row, pose, positions) of a database folder, read once per worker process
    (through ``Database.records``, as ``Database.__iter__`` builds its samples: one
    table-to-records pass, not a pandas row lookup per sample, which costs more than some
    tasks' own work)."""
    from dbtools import dbformat
    from dbtools.database import Database

    stamp = os.stat(os.path.join(root, dbformat.POSES)).st_mtime_ns  # a rebuilt folder reloads
    opened = _OPENED.get(root)
    if opened is None or opened[0] != stamp:
        rows = {r["id"]: (r, pose, pos) for r, pose, pos in Database.open(root).records()}
        opened = _OPENED[root] = (stamp, rows)
    return opened[1]


def _from_ref(item: Any) -> Any:
    if not isinstance(item, SampleRef):
        return item
    from pathlib import Path

    from dbtools.database import Sample

    root, sid = item
    row, pose, positions = _open_rows(root)[sid]
    return Sample(Path(root), row, pose.copy(), positions.copy())


class SharedRef(str):
    """Path of a pickled ``shared`` object on a file system the workers share: what a Dask
    task carries instead of the object (each worker loads it once per map)."""

    __slots__ = ()


#: per worker process: shared-object file -> the object (the last few, newest last)
_SHARED: dict[str, Any] = {}
_SHARED_KEEP = 4


def _load_shared(shared: Any) -> Any:
    if not isinstance(shared, SharedRef):
        return shared
    obj = _SHARED.get(shared)
    if obj is None:
        import pickle

        with open(shared, "rb") as f:
            obj = pickle.load(f)
        _SHARED[shared] = obj
        while len(_SHARED) > _SHARED_KEEP:
            _SHARED.pop(next(iter(_SHARED)))
    return obj


def _call_with(fn: Callable, shared: Any, chunk: Sequence) -> tuple[list, int, float, float]:
    """One task: ``fn`` over a chunk; (results, worker pid, task CPU s, task wall s)."""
    c0, w0 = time.thread_time(), time.perf_counter()
    shared = _load_shared(shared)
    out = [fn(shared, _from_ref(x)) for x in chunk]
    return out, os.getpid(), time.thread_time() - c0, time.perf_counter() - w0


def _timed_job(fn: Callable, args: tuple) -> tuple[Any, int, float, float]:
    c0, w0 = time.thread_time(), time.perf_counter()
    out = fn(*args)
    return out, os.getpid(), time.thread_time() - c0, time.perf_counter() - w0


def new_stats() -> dict:
    """Empty work counters (see :attr:`Executor.stats`)."""
    return {
        "maps": 0,
        "tasks": 0,
        "jobs": 0,
        "task_cpu_s": 0.0,
        "task_wall_s": 0.0,
        "critical_cpu_s": 0.0,
        "per_worker_cpu_s": {},
        "per_fn": {},
    }


#: the counters are updated by maps that may run at once from several client threads
_STATS_LOCK = threading.Lock()


class _Done:
    """A job that already ran (the serial executor's ``submit``)."""

    def __init__(self, value: Any) -> None:
        self._value = value

    def result(self) -> Any:
        return self._value


class _TimedJob:
    """A submitted job whose result also carries the worker's timing (counted on ``result``)."""

    def __init__(self, future: Any, stats: dict) -> None:
        self._future, self._stats, self._done = future, stats, False

    def result(self) -> Any:
        value, pid, cpu, wall = self._future.result()
        with _STATS_LOCK:
            if not self._done:
                self._done = True
                _count_job(self._stats, pid, cpu, wall)
        return value


def _count_job(st: dict, pid: int, cpu: float, wall: float) -> None:
    st["jobs"] += 1
    st["task_cpu_s"] += cpu
    st["task_wall_s"] += wall
    st["critical_cpu_s"] += cpu  # a job runs beside the maps; counted as if alone
    st["per_worker_cpu_s"][pid] = st["per_worker_cpu_s"].get(pid, 0.0) + cpu


def _count(stats: dict, parts: list, fn: Callable | None = None) -> list:
    """Add one map's task timings to ``stats``; the results, flattened in order."""
    with _STATS_LOCK:
        _count_locked(stats, parts, fn)
    return [r for part in parts for r in part[0]]


def _count_locked(stats: dict, parts: list, fn: Callable | None) -> None:
    per_worker: dict[int, float] = {}
    for _, pid, cpu, wall in parts:
        stats["tasks"] += 1
        stats["task_cpu_s"] += cpu
        stats["task_wall_s"] += wall
        per_worker[pid] = per_worker.get(pid, 0.0) + cpu
        stats["per_worker_cpu_s"][pid] = stats["per_worker_cpu_s"].get(pid, 0.0) + cpu
    stats["maps"] += 1
    critical = max(per_worker.values(), default=0.0)
    stats["critical_cpu_s"] += critical
    if fn is not None:  # per mapped function: items, task CPU, busiest worker's CPU
        f = stats.setdefault("per_fn", {}).setdefault(
            getattr(fn, "__qualname__", str(fn)),
            {"maps": 0, "items": 0, "cpu_s": 0.0, "critical_cpu_s": 0.0},
        )
        f["maps"] += 1
        f["items"] += sum(len(p[0]) for p in parts)
        f["cpu_s"] += sum(p[2] for p in parts)
        f["critical_cpu_s"] += critical


def _chunks(items: Sequence, n: int) -> list[list]:
    size = max(1, -(-len(items) // n))
    return [list(items[i : i + size]) for i in range(0, len(items), size)]


class Executor(ABC):
    """Maps ``fn(shared, item)`` over items; results in input order."""

    workers: int = 1
    #: True when ``map`` runs in the caller's process (the serial executor)
    in_process: bool = False
    #: work counters of the workers (``new_stats``); the serial executor counts nothing
    stats: dict

    @abstractmethod
    def map(self, fn: Callable[[Any, Any], Any], items: Sequence, shared: Any = None) -> list:
        """``[fn(shared, x) for x in items]``, possibly in parallel."""

    def submit(self, fn: Callable, *args: Any) -> Any:
        """Run ``fn(*args)`` (a module-level function) as one job; ``.result()`` waits for it."""
        return _Done(fn(*args))

    def close(self) -> None:  # noqa: B027 - a default, not an abstract method
        """Release workers (no-op for the serial executor)."""

    def describe(self) -> str:
        return f"{type(self).__name__}(workers={self.workers})"

    def __enter__(self) -> "Executor":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class SerialExecutor(Executor):
    """The reference: every item here and now, in order.  It counts its maps like the
    parallel executors (``stats``: CPU of this thread per mapped function and per job), so
    that a bench sets the workers' task CPU beside the serial CPU of the same work."""

    in_process = True

    def __init__(self) -> None:
        self.stats = new_stats()

    def map(self, fn, items, shared=None):
        c0, w0 = time.thread_time(), time.perf_counter()
        out = [fn(shared, x) for x in items]
        if out:
            count_serial(self, fn, out, time.thread_time() - c0, time.perf_counter() - w0)
        return out

    def submit(self, fn, *args):
        value, pid, cpu, wall = _timed_job(fn, args)
        with _STATS_LOCK:
            _count_job(self.stats, pid, cpu, wall)
        return _Done(value)


def count_serial(ex: Executor, fn: Callable, out: list, cpu_s: float, wall_s: float) -> None:
    """Count a loop the caller ran itself over ``out`` (e.g. with a progress bar) as one map
    of ``fn`` on the serial executor ``ex``."""
    _count(ex.stats, [(out, os.getpid(), cpu_s, wall_s)], fn)


class ProcessExecutor(Executor):
    """A local process pool, started on first use and kept until ``close()``.

    ``shared`` travels with each chunk (pickled once per chunk, not per item), so one pool
    serves successive maps with different shared objects; ``chunks_per_worker`` trades load
    balance against that pickling.
    """

    def __init__(self, workers: int | None = None, chunks_per_worker: int = 4) -> None:
        self.workers = workers or os.cpu_count() or 1
        self.chunks_per_worker = chunks_per_worker
        self._pool = None
        self._pool_lock = threading.Lock()
        self.stats = new_stats()

    def _get_pool(self):
        with self._pool_lock:  # maps from several client threads start one pool
            return self._start_pool()

    def _start_pool(self):
        if self._pool is None:
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor

            ctx = mp.get_context("spawn")  # no forked copies of open3d / numba thread pools
            self._pool = ProcessPoolExecutor(self.workers, mp_context=ctx, initializer=pin_threads)
        return self._pool

    def map(self, fn, items, shared=None):
        items = list(items)
        if not items:
            return []
        chunks = _chunks([_to_ref(x) for x in items], self.workers * self.chunks_per_worker)
        pool = self._get_pool()
        parts = list(pool.map(_call_with, [fn] * len(chunks), [shared] * len(chunks), chunks))
        return _count(self.stats, parts, fn)

    def submit(self, fn, *args):
        return _TimedJob(self._get_pool().submit(_timed_job, fn, args), self.stats)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None


#: Dask settings of a local cluster (the nanny hands them to the worker processes): fewer
#: of the servers' periodic callbacks, each of which takes the GIL from a task
_QUIET_CLUSTER = {
    "distributed.worker.profile.enabled": False,  # stack sampling every 10 ms
    "distributed.admin.system-monitor.gil.enabled": False,  # GIL polling every 1 ms
    "distributed.admin.system-monitor.interval": "2s",
    "distributed.admin.tick.interval": "500ms",  # event-loop health check, every 20 ms
    "distributed.worker.memory.monitor-interval": "1s",
    "distributed.scheduler.work-stealing": False,  # tasks are queued on the scheduler anyway
    "distributed.scheduler.active-memory-manager.start": False,
}


_SPAWN_ENV = "distributed.nanny.pre-spawn-environ"


def _worker_environ() -> dict:
    """The environment a local cluster's nanny gives its worker processes: Dask's own, with
    every library at one thread, but without its ``MALLOC_TRIM_THRESHOLD_=65536``.  Setting
    that fixes glibc's thresholds (no dynamic mmap threshold), so every frame-sized array is
    a fresh mmap, zero-filled page by page: 5-6x the page faults of the serial process and
    ~25 % more CPU per frame task (measured on the ASL features); the workers then allocate
    like the serial run."""
    import dask
    import distributed  # noqa: F401 - loads the nanny's defaults into dask.config

    env = {k: v for k, v in dict(dask.config.get(_SPAWN_ENV, {})).items()}
    env.pop("MALLOC_TRIM_THRESHOLD_", None)
    # not NUMBA_NUM_THREADS: the nanny sets these in the client's own process too, and numba
    # refuses a new value there once its threads run; pin_threads sets it in each worker first
    env.update({v: "1" for v in _THREAD_VARS if v != "NUMBA_NUM_THREADS"})
    env.setdefault("OMP_WAIT_POLICY", os.environ.get("OMP_WAIT_POLICY", "PASSIVE"))
    return env


class DaskExecutor(Executor):
    """Dask distributed: ``address`` of a running scheduler, or ``local:N`` for a local cluster.

    A local cluster has N worker processes of one thread each (``processes=True``,
    ``threads_per_worker=1``), every library in them pinned to one thread.  Each ``map``
    sends the samples as (folder, id) in ``workers * chunks_per_worker`` tasks; the workers
    read the frames from the folder.  ``shared`` is pickled once per map into ``shared_dir``
    (a folder every worker sees: a temporary folder for a local cluster) and the tasks carry
    its path; each worker loads it once.  Without a ``shared_dir`` (a remote scheduler) it is
    broadcast to every worker with ``Client.scatter``, which costs several scheduler round
    trips per map (seconds on a loaded machine).
    """

    def __init__(
        self, address: str, chunks_per_worker: int = 4, shared_dir: str | None = None
    ) -> None:
        try:
            from distributed import Client, LocalCluster
        except ImportError:
            raise UserError("--scheduler needs Dask: pip install 'handdb[dask]'") from None
        self._cluster = None
        self._tmp = None
        if address.startswith("local:"):
            n_text = address.split(":", 1)[1] or "2"
            if not n_text.isdigit() or int(n_text) < 1:
                raise UserError(f"--scheduler local:N needs N >= 1 workers, got {address!r}")
            import logging

            import dask

            # the nanny applies the workers' environment with os.environ.update in this
            # process before it spawns them: the client's own environment is put back after
            spawn_env = _worker_environ()
            saved = {k: os.environ.get(k) for k in spawn_env}
            try:
                # the servers' own monitors take the GIL from the task thread many times a
                # second; on a loaded machine each hand-over waits for a time slice
                with dask.config.set(_QUIET_CLUSTER | {_SPAWN_ENV: spawn_env}):
                    self._cluster = LocalCluster(
                        n_workers=int(n_text),
                        threads_per_worker=1,
                        processes=True,
                        dashboard_address=None,
                        silence_logs=logging.ERROR,
                    )
            finally:
                for k, v in saved.items():
                    if v is None:
                        os.environ.pop(k, None)
                    else:
                        os.environ[k] = v
            self.client = Client(self._cluster)
            if shared_dir is None:
                import tempfile

                self._tmp = tempfile.TemporaryDirectory(prefix="handdb-dask-")
                shared_dir = self._tmp.name
        else:
            try:
                self.client = Client(address, timeout="10s")
            except OSError as e:
                raise UserError(f"cannot reach the Dask scheduler at {address}: {e}") from None
        self.client.run(pin_threads)
        self.workers = max(1, len(self.client.scheduler_info()["workers"]))
        self.chunks_per_worker = chunks_per_worker
        self.shared_dir = shared_dir
        self.stats = new_stats()
        self.stats["scatter_s"] = 0.0

    def _share(self, shared: Any) -> Any:
        """What the tasks carry for ``shared``: a file path, or a scattered future."""
        if self.shared_dir is None:
            return self.client.scatter([shared], broadcast=True)[0]
        import pickle
        import uuid

        # one file per map (a fresh copy per map and worker, as a scatter would give)
        path = os.path.join(self.shared_dir, f"shared-{uuid.uuid4().hex}.pkl")
        with open(path + ".tmp", "wb") as f:
            pickle.dump(shared, f, protocol=pickle.HIGHEST_PROTOCOL)
        os.replace(path + ".tmp", path)  # a worker never sees half a file
        return SharedRef(path)

    def map(self, fn, items, shared=None):
        items = list(items)
        if not items:
            return []
        t0 = time.perf_counter()
        shared_f = self._share(shared) if shared is not None else None
        with _STATS_LOCK:
            self.stats["scatter_s"] += time.perf_counter() - t0
        chunks = _chunks([_to_ref(x) for x in items], self.workers * self.chunks_per_worker)
        try:
            futures = [self.client.submit(_call_with, fn, shared_f, c, pure=False) for c in chunks]
            parts = self.client.gather(futures)
        finally:
            if isinstance(shared_f, SharedRef):
                os.unlink(shared_f)
        del futures, shared_f  # a scattered object is released on the workers
        return _count(self.stats, parts, fn)

    def submit(self, fn, *args):
        return _TimedJob(self.client.submit(_timed_job, fn, args, pure=False), self.stats)

    def describe(self) -> str:
        return f"DaskExecutor({self.client.scheduler.address}, workers={self.workers})"

    def close(self) -> None:
        self.client.close()
        if self._cluster is not None:
            self._cluster.close()
        if self._tmp is not None:
            self._tmp.cleanup()


def make_executor(workers: int | None = None, scheduler: str | None = None) -> Executor:
    """The executor for CLI flags ``--workers N`` / ``--scheduler ADDRESS``."""
    if scheduler:
        return DaskExecutor(scheduler)
    if workers is not None and workers < 1:
        raise UserError(f"--workers must be at least 1, got {workers}")
    if workers == 1:
        return SerialExecutor()
    return ProcessExecutor(workers)
