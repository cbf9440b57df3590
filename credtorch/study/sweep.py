"""Where the independent runs of an experiment execute: one interface, two backends.

A backend takes a picklable module-level function and jobs ``(index, argument)`` and calls
``on_result(index, fn(argument))`` in the calling process as each job finishes, in whatever order they
finish; jobs start in the order given. The caller puts results back in its own order, so nothing depends on
the scheduling, and both backends call the very same function, so they give the same results.

Progress from inside a job: ``fn`` may call :func:`report_progress` ``(value)`` (e.g. after each iteration of
a run) in whatever process it runs; with an ``on_progress`` callback the backend calls
``on_progress(index, value)`` in the calling process (from the thread that called ``run``, like
``on_result``). Messages travel through a queue (a ``multiprocessing`` queue to the pool's workers, a
``ray.util.queue.Queue`` actor on Ray), so they may arrive a little late, even after the job's result, and a
message still in flight when a job finishes may be dropped: treat them as a display, never as data.

- :class:`ProcessBackend` (``--backend process``, the default): a ``spawn`` process pool on this machine, or
  the calling process itself for one worker. A worker process that dies (killed, out of memory) breaks the
  pool: the jobs that had finished are kept, the pool is started again for the rest, up to ``max_retries``
  times, and then :class:`~credtorch.errors.CredError` is raised. A job that raises an exception is not
  retried: the exception propagates (the other workers are stopped).
- :class:`RayBackend` (``--backend ray``): one ``ray.remote`` task per job. By default a local Ray cluster of
  ``processes`` CPUs on the loopback address, started for the sweep and shut down after it; with an
  ``address`` it joins an existing cluster (whose nodes must have credtorch installed) and leaves it running.
  A task whose worker dies is retried by Ray up to ``max_retries`` times. Ray is imported only here.

Either way SIGTERM to the calling process stops the sweep and its workers (it becomes ``SystemExit``).
"""

from __future__ import annotations

import os
import queue as queue_module
import signal
import sys
import threading
from typing import Any, Callable, Sequence

from credtorch.errors import CredError

Job = tuple[int, Any]
OnResult = Callable[[int, Any], None]
OnProgress = Callable[[int, Any], None]

#: How often (seconds) the calling process looks for progress messages while it waits for results.
PROGRESS_POLL_S = 0.25

#: In a process running a job: where :func:`report_progress` sends its value (``None``: nobody listens).
_channel: Callable[[Any], None] | None = None


def report_progress(value: Any) -> None:
    """Tell the caller of the sweep how far the running job got (``value`` must be picklable; a no-op when
    the caller asked for no progress). See the module docstring."""
    if _channel is not None:
        _channel(value)


def _run_job(fn: Callable[[Any], Any], index: int, arg: Any, send: Callable[[Any], None] | None) -> Any:
    """``fn(arg)`` with :func:`report_progress` sending ``(index, value)`` through ``send``."""
    global _channel
    previous = _channel
    _channel = None if send is None else (lambda value: send((index, value)))
    try:
        return fn(arg)
    finally:
        _channel = previous


_pool_queue = None  # the progress queue of a pool worker (set by _init_pool_worker)


def _init_pool_worker(queue) -> None:
    global _pool_queue
    _pool_queue = queue


def _pool_job(fn: Callable[[Any], Any], index: int, arg: Any) -> Any:
    """What a pool worker runs: ``fn(arg)``, its progress put on the pool's queue."""
    return _run_job(fn, index, arg, None if _pool_queue is None else _pool_queue.put)


def _ray_job(fn: Callable[[Any], Any], index: int, arg: Any, queue) -> Any:
    """What a Ray task runs: ``fn(arg)``, its progress put on the sweep's Ray queue."""
    return _run_job(fn, index, arg, None if queue is None else queue.put_nowait)

BACKENDS = ("process", "ray")

RAY_MISSING = "the ray backend needs Ray, which is not installed (pip install ray, or pip install -e '.[dev]')"


class Backend:
    """Runs jobs; see the module docstring."""

    name = "?"

    def run(self, fn: Callable[[Any], Any], jobs: Sequence[Job], on_result: OnResult,
            on_progress: OnProgress | None = None) -> None:
        raise NotImplementedError


def _sigterm_as_exit(signum, frame):  # pragma: no cover - exercised by the CLI test in a subprocess
    sys.exit(128 + signum)


class _SigtermAsExit:
    """SIGTERM becomes ``SystemExit`` while the sweep runs, so its ``finally`` stops the workers (a spawn
    worker or a local Ray cluster would otherwise run on after its parent is gone)."""

    def __enter__(self):
        self.previous = None
        if threading.current_thread() is threading.main_thread():
            self.previous = signal.signal(signal.SIGTERM, _sigterm_as_exit)
        return self

    def __exit__(self, *exc):
        if self.previous is not None:
            signal.signal(signal.SIGTERM, self.previous)
        return False


class ProcessBackend(Backend):
    name = "process"

    def __init__(self, processes: int | None = None, max_retries: int = 2):
        self.processes = processes or os.cpu_count() or 1
        self.max_retries = max_retries

    def run(self, fn, jobs, on_result, on_progress=None):
        if self.processes == 1 or len(jobs) <= 1:
            send = None if on_progress is None else (lambda msg: on_progress(*msg))
            for i, arg in jobs:
                on_result(i, _run_job(fn, i, arg, send))
            return
        import multiprocessing as mp  # lazy: keeps 'cred --help' fast
        from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait  # lazy: keeps 'cred --help' fast
        from concurrent.futures.process import BrokenProcessPool  # lazy: keeps 'cred --help' fast

        ctx = mp.get_context("spawn")
        pending = list(jobs)
        deaths = 0
        with _SigtermAsExit():
            while pending:
                # a fresh queue per pool: a worker killed while writing may leave the old one's lock held
                progress = ctx.Queue() if on_progress is not None else None

                def drain() -> None:
                    while progress is not None:
                        try:
                            i, value = progress.get_nowait()
                        except (queue_module.Empty, OSError, EOFError, ValueError):
                            return
                        on_progress(i, value)

                pool = ProcessPoolExecutor(max_workers=min(self.processes, len(pending)), mp_context=ctx,
                                           initializer=_init_pool_worker, initargs=(progress,))
                clean = False
                try:
                    futures = {pool.submit(_pool_job, fn, i, arg): (i, arg) for i, arg in pending}  # FIFO
                    left = []
                    waiting = set(futures)
                    while waiting:
                        finished, waiting = wait(waiting, timeout=PROGRESS_POLL_S if progress else None,
                                                 return_when=FIRST_COMPLETED)
                        drain()
                        for fut in finished:
                            try:
                                result = fut.result()
                            except BrokenProcessPool:
                                left.append(futures[fut])
                                continue
                            on_result(futures[fut][0], result)
                    clean = True
                finally:
                    _stop(pool, graceful=clean)
                    if progress is not None:
                        if clean:
                            drain()
                        progress.close()
                if left:
                    deaths += 1
                    if deaths > self.max_retries:
                        raise CredError(f"a worker process died {deaths} times ({len(left)} runs unfinished); "
                                        "the finished runs are kept: run the same command again to resume")
                    order = {i: k for k, (i, _) in enumerate(jobs)}
                    pending = sorted(left, key=lambda job: order[job[0]])
                else:
                    pending = []


def _stop(pool, graceful: bool) -> None:
    if graceful:
        pool.shutdown(wait=True)
        return
    # a job failed, or the caller is leaving (SIGTERM, KeyboardInterrupt): the running jobs are not awaited
    procs = list((getattr(pool, "_processes", None) or {}).values())
    for p in procs:
        try:
            p.terminate()
        except Exception:  # pragma: no cover - already gone
            pass
    for p in procs:
        p.join(timeout=10)
    pool.shutdown(wait=False, cancel_futures=True)


def import_ray():
    """The ``ray`` module, or :class:`CredError` when it is not installed."""
    try:
        import ray  # lazy: optional package ray
    except ImportError:
        raise CredError(RAY_MISSING) from None
    return ray


class RayBackend(Backend):
    name = "ray"

    #: object store of a local cluster: results are small dicts, and the machine is shared
    OBJECT_STORE_BYTES = 128 * 1024 ** 2

    def __init__(self, processes: int | None = None, address: str | None = None, max_retries: int = 3):
        self.processes = processes or os.cpu_count() or 1
        self.address = address
        self.max_retries = max_retries

    def _init(self, ray) -> bool:
        """Connects or starts a cluster; True when this sweep started it (and so shuts it down)."""
        if ray.is_initialized():
            return False
        import logging  # lazy: keeps 'cred --help' fast

        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # never phone home
        try:
            if self.address:
                ray.init(address=self.address, logging_level=logging.WARNING)
            else:
                ray.init(num_cpus=self.processes, include_dashboard=False, _node_ip_address="127.0.0.1",
                         object_store_memory=self.OBJECT_STORE_BYTES, logging_level=logging.WARNING)
        except ConnectionError as e:
            raise CredError(f"cannot reach the Ray cluster at {self.address}: {e}") from None
        return True

    def run(self, fn, jobs, on_result, on_progress=None):
        ray = import_ray()
        from ray.exceptions import WorkerCrashedError  # lazy: optional package ray

        with _SigtermAsExit():
            started = self._init(ray)
            refs: dict = {}
            progress = None
            try:
                if on_progress is not None:
                    from ray.util.queue import Queue  # lazy: optional package ray

                    progress = Queue(actor_options={"num_cpus": 0})  # takes no CPU from the runs

                def drain() -> None:
                    if progress is None:
                        return
                    n = progress.qsize()
                    for i, value in (progress.get_nowait_batch(n) if n else ()):
                        on_progress(i, value)

                remote = ray.remote(num_cpus=1, max_retries=self.max_retries)(_ray_job)
                refs = {remote.remote(fn, i, arg, progress): i for i, arg in jobs}  # in the jobs' order
                pending = list(refs)
                while pending:
                    ready, pending = ray.wait(pending, num_returns=1,
                                              timeout=PROGRESS_POLL_S if progress is not None else None)
                    drain()
                    for ref in ready:
                        try:
                            result = ray.get(ref)
                        except WorkerCrashedError:
                            raise CredError(f"a Ray worker died {self.max_retries + 1} times on one run; the "
                                            "finished runs are kept: run the same command again to resume") from None
                        on_result(refs.pop(ref), result)
                drain()
            finally:
                for ref in list(refs):  # left over after an error or a signal
                    try:
                        ray.cancel(ref, force=True)
                    except Exception:  # pragma: no cover - finished meanwhile
                        pass
                if progress is not None:
                    try:
                        progress.shutdown(force=True)
                    except Exception:  # pragma: no cover - the cluster is going anyway
                        pass
                if started:
                    ray.shutdown()


def make_backend(name: str = "process", processes: int | None = None, address: str | None = None) -> Backend:
    """The backend ``name`` with ``processes`` workers (``None``: one per core); :class:`CredError` for an
    unknown name, a number of workers below 1, or an address without Ray."""
    if processes is not None and (isinstance(processes, bool) or int(processes) != processes or processes < 1):
        raise CredError(f"--workers must be at least 1, got {processes}")
    if name == "process":
        if address:
            raise CredError("--ray-address needs --backend ray")
        return ProcessBackend(processes)
    if name == "ray":
        import_ray()  # fail at once, before any work
        return RayBackend(processes, address)
    raise CredError(f"unknown backend {name!r} (choose from {', '.join(BACKENDS)})")
