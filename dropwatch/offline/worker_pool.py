"""Worker processes for the offline commands and the evaluation: ``--jobs``, a spawn-safe
process pool of single-threaded workers, and results taken back in submission order.

Spawn, not fork: the parent may hold threads (progress bars, rich, OpenBLAS) and open plugins,
which a forked child would inherit half-copied. Each worker is held to one thread of OpenBLAS
and OpenCV: N workers on N cores would otherwise each start N threads, and on the small matrices
this code uses those threads cost more than they give (measured: a quick ``targets`` section
took 14.1 s with OpenBLAS's threads, 11.3 s without).

Every worker ends with the parent. On an error, Ctrl-C or SIGTERM (raised in the parent as a
KeyboardInterrupt by :mod:`dropwatch.cli.interrupts`) the parent terminates its workers, waits
:data:`STOP_JOIN_S` for them and kills any still there; multiprocessing's resource tracker,
which waits for the last process holding its pipe, then exits with the parent. A parent killed
outright (``kill -9``, the OOM killer) runs no code: each worker watches for that itself and
exits within :data:`ORPHAN_CHECK_S`. Workers ignore SIGINT (see :func:`_start_worker`) but not
SIGTERM, so a worker killed from outside is a :class:`WorkerCrashed` in the parent, never a hang.
"""

from __future__ import annotations

import argparse
import contextlib
import multiprocessing
import os
import signal
import threading
import time
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Callable, Iterator, Sequence

from dropwatch.config import ConfigError

# Read by the thread pools of the numeric libraries when they load, i.e. in a fresh worker.
ONE_THREAD_ENV = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
STOP_JOIN_S = 2.0  # after terminate(): how long the workers have to exit before they are killed
ORPHAN_CHECK_S = 0.5  # how often a worker checks that its parent is still there


class WorkerCrashed(RuntimeError):
    """A worker process died (killed, out of memory, a crash in native code): its work is lost,
    and the message names that work."""


def usable_cpus() -> int:
    """The CPUs this process may run on (its affinity mask, not the machine's count)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # not on Linux
        return max(1, os.cpu_count() or 1)


def add_jobs_arg(p: argparse.ArgumentParser, what: str) -> None:
    # A string, checked by parse_jobs: argparse's own type errors print the usage too, and the
    # project's input errors are one line.
    p.add_argument("--jobs", metavar="N", default=None,
                   help=f"worker processes for {what} (default: the usable CPUs, here "
                        f"{usable_cpus()}); 1 works in this process alone")


def parse_jobs(text: str | None) -> int:
    """``--jobs``: a whole number >= 1; None (not given) is the usable CPUs."""
    if text is None:
        return usable_cpus()
    try:
        jobs = int(text)
    except (TypeError, ValueError):
        jobs = 0
    if jobs < 1 or str(text).strip() != str(jobs):
        raise ConfigError(f"--jobs: {text!r} is invalid: must be a whole number of worker "
                          "processes >= 1")
    return jobs


def _exit_when_orphaned(parent_pid: int) -> None:
    # Reparented (to init or a subreaper): the parent is gone and nobody will read our work.
    while os.getppid() == parent_pid:
        time.sleep(ORPHAN_CHECK_S)
    os._exit(1)


def _start_worker(parent_pid: int, initializer: Callable | None, initargs: tuple) -> None:
    # The parent's pid from the parent: one killed while this worker started is already gone.
    threading.Thread(target=_exit_when_orphaned, args=(parent_pid,), daemon=True,
                     name="orphan-watch").start()
    import cv2

    # Ctrl-C reaches the whole process group: the parent alone handles it (and ends the workers),
    # so the terminal gets one message, not one traceback per worker.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    cv2.setNumThreads(1)  # see the module docstring; results do not depend on it
    if initializer is not None:
        initializer(*initargs)


@contextlib.contextmanager
def _one_thread_env() -> Iterator[None]:
    # Workers are spawned lazily, on submit, and inherit the environment at that moment: it is
    # set for the pool's whole life. A value the user set is kept.
    added = [k for k in ONE_THREAD_ENV if k not in os.environ]
    for key in added:
        os.environ[key] = "1"
    try:
        yield
    finally:
        for key in added:
            os.environ.pop(key, None)


@contextlib.contextmanager
def process_pool(jobs: int, initializer: Callable | None = None,
                 initargs: tuple = ()) -> Iterator[ProcessPoolExecutor]:
    """A pool of ``jobs`` spawned workers, each running ``initializer(*initargs)`` once (a
    module-level function: it is imported by name in the worker). On leaving, work not started
    is cancelled and the workers are joined."""
    with _one_thread_env():
        pool = ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn"),
                                   initializer=_start_worker,
                                   initargs=(os.getpid(), initializer, initargs))
        try:
            yield pool
        except BaseException:
            # Nobody will read the work still running (an error, Ctrl-C, SIGTERM): end it now
            # rather than wait for it.
            stop_workers(pool)
            raise
        finally:
            pool.shutdown(wait=True, cancel_futures=True)


def stop_workers(pool: ProcessPoolExecutor, join_s: float = STOP_JOIN_S) -> None:
    """Terminate the pool's workers, wait up to ``join_s`` for them all, kill those left.
    (``_processes`` is private, but shutdown() has no way to stop running work.)"""
    processes = list((getattr(pool, "_processes", None) or {}).values())
    for process in processes:
        process.terminate()
    deadline = time.monotonic() + join_s
    for process in processes:
        process.join(max(0.0, deadline - time.monotonic()))
    for process in processes:
        if process.is_alive():  # SIGTERM caught or blocked (a plugin's handler, native code)
            process.kill()
            process.join(join_s)


def in_order(futures: Sequence[Future], describe: Callable[[int], str]) -> Iterator[Any]:
    """Each future's result, in the order given (a worker's own exception is raised as it
    is). If a worker died, :class:`WorkerCrashed` names, through ``describe(i)``, the work from
    the first future without a result on: none of it is returned."""
    for i, future in enumerate(futures):
        try:
            result = future.result()
        except BrokenProcessPool:
            raise WorkerCrashed(f"a worker process died; {describe(i)}") from None
        yield result
