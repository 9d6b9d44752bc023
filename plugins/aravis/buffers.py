"""The buffer pool and how a filled buffer becomes a frame's image, without a copy.

Zero copy: each buffer's memory is a numpy array allocated here and handed to Aravis with
``Aravis.Buffer.new(size, address)`` (``arv_buffer_new`` with preallocated memory: PyGObject
passes a Python int as the ``gpointer``). The stream thread writes the frame straight into it;
the frame's image is an array over that same memory. ``buffer.get_data()`` would not do: its
introspection returns the bytes as a new ``bytes`` object, a copy.

While any array made from a frame's image is alive, its buffer must not go back to the stream
(the stream would write the next frame into it). The image is made from a :class:`Lease`
object through ``__array_interface__``, so the lease is the image's ``base``; numpy's views of
views collapse their ``base`` only as far as the first array that does not own its memory, so
every slice of the image keeps the lease alive. ``weakref.finalize`` on the lease pushes the
buffer back when the last of them is gone (CPython frees it the moment its last reference
goes, on whatever thread drops it; ``push_buffer`` is thread-safe). The loop keeps one frame
until the next grab has returned, so a pool of N buffers keeps N - 2 queued; a caller that
keeps more frames than that gets copies instead (logged once), so the stream is never starved.

Full-frame coordinates: the camera sends only its region (ROI), but detectors index frames
with the views' full-frame rectangles. For a region that starts at column 0, the array is
placed ``y`` rows into a larger allocation: the image is ``y + h`` rows tall, its top ``y``
rows a zeroed guard band that Aravis never writes (calloc'd pages: no memory is used for it),
and every pixel at (u, v) is the sensor's pixel (u, v). A region with ``x > 0`` cannot be laid
out so (rows of the region are contiguous), and Bayer or RGB frames are converted anyway, so
those cost one copy into a new full-frame array (zeros outside the region).
"""

from __future__ import annotations

import logging
import threading
import weakref

import cv2
import numpy as np

log = logging.getLogger(__name__)

# GenICam pixel format -> (numpy dtype of the camera's pixels, channels, cv2 code to luminance).
# OpenCV names Bayer patterns by the second row; its *RGGB-style aliases use GenICam's names.
FORMATS = {
    "Mono8": (np.uint8, 1, None),
    "Mono12": (np.uint16, 1, None),  # unpacked: 12 significant bits in 16
    "Mono16": (np.uint16, 1, None),
    "BayerRG8": (np.uint8, 1, cv2.COLOR_BayerRGGB2GRAY),
    "BayerGB8": (np.uint8, 1, cv2.COLOR_BayerGBRG2GRAY),
    "BayerGR8": (np.uint8, 1, cv2.COLOR_BayerGRBG2GRAY),
    "BayerBG8": (np.uint8, 1, cv2.COLOR_BayerBGGR2GRAY),
    "RGB8": (np.uint8, 3, cv2.COLOR_RGB2GRAY),
}


class Lease:
    """Holds one popped buffer while any array over its memory is alive."""

    __slots__ = ("__array_interface__", "slot", "__weakref__")

    def __init__(self, slot: "Slot", shape: tuple[int, ...], dtype, offset: int) -> None:
        self.slot = slot  # keeps the memory (slot.memory) alive as long as the image
        self.__array_interface__ = {
            "shape": shape, "typestr": np.dtype(dtype).str, "version": 3,
            "data": (slot.address + offset, True)}  # True: read-only


class Slot:
    """One buffer: the numpy memory and the Aravis buffer that writes into it."""

    __slots__ = ("memory", "address", "buffer")

    def __init__(self, aravis, guard_bytes: int, payload_bytes: int) -> None:
        self.memory = np.zeros(guard_bytes + payload_bytes, np.uint8)  # calloc: lazy pages
        self.address = self.memory.ctypes.data
        self.buffer = aravis.Buffer.new(payload_bytes, self.address + guard_bytes)


class BufferPool:
    """N buffers queued to one stream; :meth:`lease` hands one out until its image dies."""

    def __init__(self, aravis, stream, payload_bytes: int, guard_bytes: int, n: int,
                 name: str) -> None:
        self.stream, self.name, self.guard_bytes = stream, name, guard_bytes
        self.slots = [Slot(aravis, guard_bytes, payload_bytes) for _ in range(n)]
        self._by_buffer = {id(s.buffer): s for s in self.slots}
        self._lock = threading.Lock()
        self._out = 0  # buffers leased to images still alive
        self._closed = False
        self._warned = False
        for s in self.slots:
            stream.push_buffer(s.buffer)

    def slot_of(self, buffer) -> Slot:
        slot = self._by_buffer.get(id(buffer))
        if slot is None or slot.buffer is not buffer:  # not one of ours: never expected
            raise RuntimeError(f"{self.name}: the stream returned a buffer it was not given")
        return slot

    def requeue(self, slot: Slot) -> None:
        with self._lock:
            if not self._closed:
                self.stream.push_buffer(slot.buffer)

    def can_lease(self) -> bool:
        """Whether leasing one more buffer leaves at least one queued (else: copy)."""
        with self._lock:
            ok = len(self.slots) - self._out - 1 >= 1
        if not ok and not self._warned:
            self._warned = True
            log.info("%s: the caller keeps %d frames of %d buffers; further frames are copies",
                     self.name, self._out, len(self.slots))
        return ok

    def lease(self, slot: Slot, shape, dtype, offset: int) -> np.ndarray:
        """A read-only array over the slot's memory; the buffer is requeued when it dies."""
        lease = Lease(slot, shape, dtype, offset)
        with self._lock:
            self._out += 1
        weakref.finalize(lease, self._release, slot)
        image = np.asarray(lease)
        assert not image.flags.writeable  # the interface says read-only
        return image

    def _release(self, slot: Slot) -> None:
        with self._lock:
            self._out -= 1
            if not self._closed:
                self.stream.push_buffer(slot.buffer)

    def drain(self) -> int:
        """Requeue frames already waiting in the stream's output (stale for a new trigger)."""
        n = 0
        while (buffer := self.stream.try_pop_buffer()) is not None:
            self.requeue(self.slot_of(buffer))
            n += 1
        return n

    def close(self) -> None:
        """No buffer goes back to the stream from now on; leased images stay valid (each lease
        holds its memory)."""
        with self._lock:
            self._closed = True
            self.stream = None  # the session's reference is then the stream's last

    @property
    def leased(self) -> int:
        with self._lock:
            return self._out


def image_of(pool: BufferPool, slot: Slot, fmt: str, region: tuple[int, int, int, int],
             frame_shape: tuple[int, int]) -> np.ndarray:
    """The frame's image in full-frame coordinates, read-only: an array over the buffer's own
    memory when the region starts at column 0 and the format is mono (zero copy), else a new
    array. The slot is leased (zero copy) or requeued (copied) before this returns."""
    dtype, channels, code = FORMATS[fmt]
    x, y, w, h = region
    if code is None and x == 0 and pool.guard_bytes == y * w * np.dtype(dtype).itemsize \
            and pool.can_lease():
        return pool.lease(slot, frame_shape, dtype, 0)
    raw = np.asarray(Lease(slot, (h, w, channels) if channels > 1 else (h, w), dtype,
                           pool.guard_bytes))
    try:
        out = np.zeros(frame_shape, dtype)
        if code is None:
            out[y:y + h, x:x + w] = raw
        else:
            out[y:y + h, x:x + w] = cv2.cvtColor(raw, code)
    finally:
        del raw
        pool.requeue(slot)
    out.flags.writeable = False
    return out
