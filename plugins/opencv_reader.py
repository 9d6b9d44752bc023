"""The thread that owns an OpenCV capture (what it decodes becomes grey through
``dropwatch.api.to_luminance``).

``cv2.VideoCapture.read`` has no timeout of its own on most backends (a V4L2 camera that gets
no trigger blocks in the driver), and a capture must not be used from two threads at once. So
one daemon thread makes every call on the capture, and ``grab`` waits for it with its own
timeout; a read that outlives its timeout is left to finish on that thread and its frame is
thrown away, because it belongs to the exposure the caller already gave up on.
"""

from __future__ import annotations

import queue
import threading
from typing import Any, Callable


class Job:
    def __init__(self, fn: Callable[[], Any]) -> None:
        self.fn = fn
        self.done = threading.Event()
        self.value: Any = None
        self.error: BaseException | None = None

    def result(self) -> Any:
        if self.error is not None:
            raise self.error
        return self.value


class Reader:
    """Runs submitted calls one at a time, in order, on one daemon thread (a blocked read
    must not keep the interpreter from exiting)."""

    def __init__(self, name: str) -> None:
        self._jobs: queue.SimpleQueue = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._run, name=f"opencv-{name}", daemon=True)
        self._thread.start()

    def submit(self, fn: Callable[[], Any]) -> Job:
        job = Job(fn)
        self._jobs.put(job)
        return job

    def stop(self) -> None:
        self._jobs.put(None)

    def _run(self) -> None:
        while (job := self._jobs.get()) is not None:
            try:
                job.value = job.fn()
            except BaseException as exc:  # handed to the caller of grab, not lost on this thread
                job.error = exc
            finally:
                job.done.set()
