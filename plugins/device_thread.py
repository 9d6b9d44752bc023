"""The thread that owns a device: every call on an OpenCV capture or a GenICam camera is made
from one daemon thread, and callers wait for it with their own deadlines.

``cv2.VideoCapture.read`` has no timeout of its own on most backends (a V4L2 camera that gets
no trigger blocks in the driver), an Aravis control command may wait seconds for a lost camera,
and neither may be used from two threads at once. A call that outlives its caller's timeout is
left to finish on the thread; what it returns belongs to the exposure the caller gave up on.
The thread is a daemon, so a call that blocks for good does not keep the interpreter from
exiting.
"""

from __future__ import annotations

import queue
import threading
from typing import Any, Callable


class Job:
    """One submitted call: ``fn(job)``; ``stage`` is what the worker is doing for it, for the
    messages of a caller that gave up waiting."""

    def __init__(self, fn: Callable[["Job"], Any]) -> None:
        self.fn = fn
        self.stage = "queued"
        self.done = threading.Event()
        self.value: Any = None
        self.error: BaseException | None = None

    def result(self) -> Any:
        if self.error is not None:
            raise self.error
        return self.value


class Worker:
    """Runs submitted jobs one at a time, in order, on one daemon thread named ``name``."""

    def __init__(self, name: str) -> None:
        self._jobs: queue.SimpleQueue = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def submit(self, fn: Callable[[Job], Any]) -> Job:
        job = Job(fn)
        self._jobs.put(job)
        return job

    def run(self, fn: Callable[[Job], Any]) -> Any:
        """Submit ``fn`` and wait for it, however long it takes."""
        job = self.submit(fn)
        job.done.wait()
        return job.result()

    def stop(self) -> None:
        self._jobs.put(None)

    def _run(self) -> None:
        while (job := self._jobs.get()) is not None:
            try:
                job.value = job.fn(job)
            except BaseException as exc:  # handed to the caller waiting for it, not lost here
                job.error = exc
            finally:
                job.done.set()
