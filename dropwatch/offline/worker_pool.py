"""Worker processes for the offline commands and the evaluation: ``--jobs``, a spawn-safe
process pool of single-threaded workers, and results taken back in submission order.

Spawn, not fork: the parent may hold threads (progress bars, rich, OpenBLAS) and open plugins,
which a forked child would inherit half-copied. Each worker is held to one thread of OpenBLAS
and OpenCV: N workers on N cores would otherwise each start N threads, and on the small matrices
this code uses those threads cost more than they give (measured: a quick ``targets`` section
took 14.1 s with OpenBLAS's threads, 11.3 s without).
"""

from __future__ import annotations

import argparse
import contextlib
import multiprocessing
import os
import signal
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Callable, Iterator, Sequence

from dropwatch.config import ConfigError

# Read by the thread pools of the numeric libraries when they load, i.e. in a fresh worker.
ONE_THREAD_ENV = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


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


def _start_worker(initializer: Callable | None, initargs: tuple) -> None:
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
                                   initializer=_start_worker, initargs=(initializer, initargs))
        try:
            yield pool
        except BaseException:
            # Nobody will read the work still running (an error, Ctrl-C): end it now rather than
            # wait for it. _processes is private, but shutdown() has no way to stop running work.
            for process in list((getattr(pool, "_processes", None) or {}).values()):
                process.terminate()
            raise
        finally:
            pool.shutdown(wait=True, cancel_futures=True)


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
