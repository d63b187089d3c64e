"""Executors: run a list of episode tasks and yield their records as they finish.

- ``local``: a :class:`concurrent.futures.ProcessPoolExecutor` over the cores (in-process
  when ``workers == 1``);
- ``ray``: the same :func:`benchmarks.harness.run_episode` as Ray tasks, on the cluster at
  ``address`` or on a local instance started for the sweep.

Every episode is seeded by its task alone, so the records do not depend on the executor
or the number of workers (except the measured times).
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from multiprocessing import get_context

from threadpoolctl import threadpool_limits

from benchmarks.harness import EpisodeTask, run_episode
from benchmarks.records import EpisodeRecord
from rmpc_env._optional import check_installed, require

__all__ = ["EXECUTOR_NAMES", "Executor", "WorkerPoolBroken", "local_executor", "make_executor", "ray_executor"]

EXECUTOR_NAMES: tuple[str, ...] = ("local", "ray")
"""Names accepted by :func:`make_executor` (and ``rmpc-bench run --executor``)."""

RAY_PURPOSE = "the ray executor (rmpc-bench run --executor ray)"
"""What needs Ray, in the message of a missing ``ray`` extra."""

Executor = Callable[[list[EpisodeTask]], Iterator[EpisodeRecord]]
"""Runs a list of tasks and yields their records in completion order."""

_SINGLE_THREAD_ENV = {name: "1" for name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")}


class WorkerPoolBroken(RuntimeError):
    """A worker process of the local pool died; the sweep stops (and can be resumed)."""


PARENT_POLL_S = 1.0
"""How often a pool worker checks that the benchmark's process is still alive (s)."""


def _watch_parent(parent_pid: int) -> None:
    """Exit this worker process as soon as its parent ``parent_pid`` is gone (killed, say):
    an orphaned worker would finish its episode, lose it and then wait forever."""

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(PARENT_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, name="rmpc-parent-watch", daemon=True).start()


def _init_worker(parent_pid: int | None = None) -> None:
    """One BLAS/torch thread per worker process: the pool already uses every core, and
    more threads per process oversubscribe them (OpenBLAS threads then spin and slow the
    online RMPC's solves several times).

    The environment variables reach the libraries loaded from now on; numpy's OpenBLAS is
    already loaded when this runs (unpickling this function imports it), so its pool is
    limited at run time.
    """
    os.environ.update(_SINGLE_THREAD_ENV)
    threadpool_limits(limits=1)
    if parent_pid is not None:
        _watch_parent(parent_pid)


def _crashed_record(task: EpisodeTask, error: BaseException) -> EpisodeRecord:
    """Record of an episode whose task raised outside :func:`run_episode`'s own handler
    (a Ray worker that died in this episode, an unpicklable result)."""
    return {
        "controller": task.controller,
        "design": task.design,
        "scenario": task.scenario,
        "mu": float(task.mu),
        "seed": int(task.seed),
        "env_config": dict(task.env_config),
        "status": "failed",
        "error": f"worker failed: {type(error).__name__}: {error}",
        "metrics": None,
        "series": None,
        "snapshot": None,
        "wall_time_s": float("nan"),
    }


def local_executor(workers: int | None = None) -> Executor:
    """Process-pool executor.

    :param workers: number of processes (default: all cores); 1 runs in this process
    """
    count = workers or os.cpu_count() or 1
    if count < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")

    def execute(tasks: list[EpisodeTask]) -> Iterator[EpisodeRecord]:
        if not tasks:
            return
        if count == 1:
            for task in tasks:
                yield run_episode(task)
            return
        pool = ProcessPoolExecutor(
            max_workers=min(count, len(tasks)),
            mp_context=get_context("spawn"),
            initializer=_init_worker,
            initargs=(os.getpid(),),
        )
        try:
            futures: dict[Future[EpisodeRecord], EpisodeTask] = {pool.submit(run_episode, task): task for task in tasks}
            pending = set(futures)
            while pending:
                finished, pending = wait(pending, return_when=FIRST_COMPLETED)
                for future in finished:
                    error = future.exception()
                    if isinstance(error, BrokenProcessPool):
                        # the pool cannot tell which episode killed it: record none of them
                        raise WorkerPoolBroken(
                            "a worker process died (killed, out of memory or crashed); the finished episodes "
                            "are saved, run the same command again to resume"
                        ) from error
                    yield _crashed_record(futures[future], error) if error is not None else future.result()
        finally:
            # on an interruption, drop the queued episodes instead of finishing them
            pool.shutdown(wait=True, cancel_futures=True)

    return execute


def ray_executor(workers: int | None = None, address: str | None = None) -> Executor:
    """Ray executor.

    :param workers: CPUs of the local Ray instance started when ``address`` is None
        (default: all cores); each episode task takes one CPU
    :param address: address of a running Ray cluster (``ray.init(address=...)``), or None
        to start a local instance for the sweep (shut down at the end)
    :raises MissingExtraError: Ray is not installed (the ``ray`` extra)
    :raises ValueError: ``workers`` is negative
    """
    check_installed("ray", "ray", RAY_PURPOSE)
    count = workers or os.cpu_count() or 1
    if count < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")

    def execute(tasks: list[EpisodeTask]) -> Iterator[EpisodeRecord]:
        if not tasks:
            return
        ray = require("ray", "ray", RAY_PURPOSE)
        started_here = False
        if not ray.is_initialized():
            runtime_env = {"env_vars": dict(_SINGLE_THREAD_ENV)}
            if address is None:
                ray.init(num_cpus=count, include_dashboard=False, log_to_driver=False, runtime_env=runtime_env)
            else:
                ray.init(address=address, log_to_driver=False, runtime_env=runtime_env)
            started_here = True
        try:
            remote_episode = ray.remote(num_cpus=1, max_retries=0)(run_episode)
            refs = {remote_episode.remote(task): task for task in tasks}
            pending = list(refs)
            while pending:
                ready, pending = ray.wait(pending, num_returns=1)
                for ref in ready:
                    try:
                        yield ray.get(ref)
                    except Exception as error:
                        yield _crashed_record(refs[ref], error)
        finally:
            if started_here:
                ray.shutdown()

    return execute


def make_executor(name: str, workers: int | None = None, address: str | None = None) -> Executor:
    """Executor by name (one of :data:`EXECUTOR_NAMES`)."""
    if name == "local":
        if address is not None:
            raise ValueError("--ray-address is only valid with the ray executor")
        return local_executor(workers)
    if name == "ray":
        return ray_executor(workers, address)
    raise ValueError(f"unknown executor {name!r}; valid: {', '.join(EXECUTOR_NAMES)}")
