"""The thread that owns an OpenCV capture, and the conversion of what it decodes to grayscale.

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

import cv2
import numpy as np

from dropwatch.api import FrameError

CHANNELS = {"blue": 0, "green": 1, "red": 2}  # OpenCV decodes colour as BGR(A)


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


def to_gray(raw: np.ndarray, channel: str, where: str) -> np.ndarray:
    """A new 2-D uint8/uint16 array from a decoded frame: the luminance (ITU-R BT.601 weights,
    as ``cv2.cvtColor``) or one colour channel; FrameError naming ``where`` for anything else."""
    if raw.dtype not in (np.uint8, np.uint16):
        raise FrameError(f"{where}: {raw.dtype} pixels; frames must be 8- or 16-bit")
    if raw.ndim == 3 and raw.shape[2] == 1:
        raw = raw[:, :, 0]
    if raw.ndim == 2:
        return raw.copy()  # the backend may decode the next frame into the same buffer
    if raw.ndim != 3 or raw.shape[2] not in (3, 4):
        raise FrameError(f"{where}: decoded frame has shape {raw.shape}, not an image")
    if channel == "luminance":
        code = cv2.COLOR_BGR2GRAY if raw.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
        return cv2.cvtColor(raw, code)
    return np.ascontiguousarray(raw[:, :, CHANNELS[channel]])
