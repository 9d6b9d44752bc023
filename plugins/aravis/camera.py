"""The ``aravis`` camera object: grab with a timeout, frame faults, a lost camera and its
reconnection, close.

Every Aravis call on the camera runs on one worker thread, and ``grab`` waits for it with its
own deadline: a GigE Vision control command to a camera that is gone blocks for Aravis's GVCP
timeout and retries (5 × 500 ms in Debian's build), longer than a grab may take. A grab whose
TriggerSoftware command (or, in the other trigger modes, the register read that checks the
camera after a frame timed out) is not answered in time raises ConnectionError; a grab that
simply got no frame raises TimeoutError. A job that outlives its grab is waited for by the next
grab, and a frame it brings is stale and goes back to the stream.

A lost camera (a control command or the check fails, or Aravis's heartbeat reports the control
lost): that grab raises ConnectionError, the session is dropped (torn down on a thread of its
own, since that too may wait for GVCP timeouts), and later grabs reopen it on the worker with
a backoff (0.5 s doubling to ``reconnect_max_s``). Each such grab waits for the attempt no
longer than its own timeout and raises ConnectionError until one succeeds.

Which frame a grab returns: software trigger: frames already waiting are stale and requeued,
then the trigger, then the frame it exposes; free_run: the next frame after the grab started;
hardware: the oldest frame waiting, since the strobe may have triggered it before ``grab``
was called.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from typing import TYPE_CHECKING

from dropwatch.api import Frame, FrameError, RigContext

from ..device_thread import Job, Worker
from ..opencv_camera import DELAY_KEY  # the strobe's current delay, µs
from .buffers import FORMATS, BufferPool, image_of
from .device import configure, open_camera, pixel_bytes

if TYPE_CHECKING:
    from .plugin import AravisCameraSettings

log = logging.getLogger(__name__)

GRACE_S = 0.1  # a frame wait given t s ends within this past t on the worker
CLOSE_TIMEOUT_S = 3.0
BACKOFF_FIRST_S = 0.5


class Session:
    """One opened camera: device, stream, buffer pool, acquisition running. Built and used on
    the worker thread."""

    def __init__(self, aravis, glib, settings: AravisCameraSettings, views) -> None:
        self.aravis, self.glib, self.trigger = aravis, glib, settings.trigger
        self.camera, self.name = open_camera(aravis, glib, settings.camera_id)
        self.device = self.camera.get_device()
        self.stream = None
        self.pool = None
        self.lost: str | None = None  # set by Aravis's heartbeat thread
        try:
            self.setup = configure(self.camera, aravis, glib, settings, views, self.name)
            x, y, w, h = self.setup.region
            zero_copy = x == 0 and FORMATS[self.setup.pixel_format][2] is None
            guard = y * w * pixel_bytes(self.setup.pixel_format) if zero_copy else 0
            self.stream = self.camera.create_stream(None, None)
            if self.stream is None:
                raise ConnectionError(f"{self.name}: cannot open a stream")
            self.pool = BufferPool(aravis, self.stream, self.camera.get_payload(), guard,
                                   settings.buffers, self.name)
            self.device.connect("control-lost", self._control_lost)
            self.camera.start_acquisition()
        except BaseException as exc:
            self.stop(lost=True)
            # without the traceback: its frames hold the camera, which would keep control of
            # the device for as long as the caller keeps the exception
            raise exc.with_traceback(None)

    def _control_lost(self, device) -> None:
        self.lost = "Aravis lost control of the camera (no heartbeat answer)"

    def capture(self, job: Job, timeout_s: float):
        """The next frame's buffer, or None when none came in ``timeout_s``."""
        if self.trigger != "hardware":
            self.pool.drain()
        if self.trigger == "software":
            job.stage = "trigger"
            self.device.execute_command("TriggerSoftware")
        job.stage = "frame"
        buffer = self.stream.timeout_pop_buffer(max(1, int(timeout_s * 1e6)))
        if buffer is None and self.trigger != "software":
            job.stage = "probe"  # no frame: is the camera still there?
            self.device.get_integer_feature_value("Width")
        return buffer

    def stop(self, lost: bool = False) -> None:
        """Stop acquisition (unless the camera is lost: every command would wait for its
        timeout) and free the stream; images still leased keep their own memory."""
        if self.pool is not None:
            self.pool.close()
        if not lost:
            try:
                self.camera.stop_acquisition()
            except self.glib.GError as exc:
                log.info("%s: stopping acquisition: %s", self.name, exc.message)
        # The last reference to the stream goes first: its finalizer joins the stream thread,
        # so nothing writes into the pool's memory by the time the pool goes. (Not
        # stream.stop_thread(): Aravis 0.8's finalizer stops the thread again and complains.)
        self.stream = None
        self.pool = self.device = self.camera = None


class AravisCamera:
    """The ``aravis`` camera (see the package's modules for how)."""

    def __init__(self, settings: AravisCameraSettings, context: RigContext, aravis,
                 glib) -> None:
        self.settings, self._context = settings, context
        self._aravis, self._glib = aravis, glib
        self._worker = Worker(f"aravis-{settings.camera_id or 'first'}")
        try:
            self._session: Session | None = self._worker.run(lambda job: self._open())
        except BaseException:
            self._worker.stop()
            raise
        self.name = self._session.name
        self.setup = self._session.setup
        self._pending: Job | None = None  # a capture that outlived its grab
        self._reconnect: Job | None = None
        self._lost_why = ""
        self._next_try_s = 0.0
        self._backoff_s = BACKOFF_FIRST_S
        self._index = 0
        self._closed = False
        log.info("%s: region %s, %s, trigger %s", self.name, list(self.setup.region),
                 self.setup.pixel_format, self.setup.trigger)

    @property
    def refused(self) -> tuple[str, ...]:
        return tuple(self.setup.refused)

    @property
    def applied(self) -> dict[str, object]:
        return dict(self.setup.applied)

    def read_feature(self, feature: str, timeout_s: float = 3.0) -> str:
        """A GenICam feature's value as the camera reports it now (read from the device, not
        a cache), for diagnostics and tests."""
        session = self._session
        if session is None:
            raise ConnectionError(f"{self.name}: camera lost")
        job = self._worker.submit(lambda j: session.device.get_feature(feature)
                                  .get_value_as_string())
        if not job.done.wait(timeout_s):
            raise TimeoutError(f"{self.name}: {feature} not read within {timeout_s:g} s")
        return job.result()

    def _open(self) -> Session:
        return Session(self._aravis, self._glib, self.settings, tuple(self._context.views))

    def grab(self, timeout_s: float) -> Frame:
        if self._closed:
            raise RuntimeError(f"{self.name}: camera is closed")
        deadline = time.monotonic() + timeout_s
        if self._session is None:
            self._reopen(deadline)
        session = self._session
        if session.lost:
            self._lose(session.lost)
        if self._pending is not None:
            job = self._pending
            if not job.done.wait(max(0.0, deadline - time.monotonic())):
                raise self._late(job, timeout_s, "an earlier grab's ")
            self._pending = None
            self._settle(session, job)
        remaining = max(0.0, deadline - time.monotonic())
        job = self._worker.submit(lambda j: session.capture(j, remaining))
        if not job.done.wait(remaining + GRACE_S):
            self._pending = job
            raise self._late(job, timeout_s, "")
        try:
            buffer = job.result()
        except self._glib.GError as exc:
            self._lose(f"{job.stage}: {exc.message}")
        if buffer is None:
            hint = " (is trigger_line wired to the strobe's camera output?)" \
                if self.settings.trigger == "hardware" else ""
            raise TimeoutError(f"{self.name}: no frame within {timeout_s:g} s{hint}")
        return self._frame(session, buffer)

    def _late(self, job: Job, timeout_s: float, whose: str) -> Exception:
        if job.stage == "trigger":
            return ConnectionError(f"{self.name}: {whose}TriggerSoftware not answered within "
                                   f"{timeout_s:g} s (camera lost?)")
        return TimeoutError(f"{self.name}: {whose}frame not received within {timeout_s:g} s")

    def _settle(self, session: Session, job: Job) -> None:
        """A capture whose grab gave up on it has ended: its frame is stale, its error real."""
        try:
            buffer = job.result()
        except self._glib.GError as exc:
            self._lose(f"{job.stage}: {exc.message}")
        if buffer is not None:
            session.pool.requeue(session.pool.slot_of(buffer))

    def _lose(self, why: str):
        """Drop the session (torn down off the worker) and raise ConnectionError."""
        session, self._session, self._pending = self._session, None, None
        self._lost_why = why
        self._next_try_s = time.monotonic()  # the next grab tries at once, then backs off
        self._backoff_s = BACKOFF_FIRST_S
        if session is not None:
            threading.Thread(target=session.stop, kwargs={"lost": True}, daemon=True,
                             name=f"aravis-drop-{self.name}").start()
        log.warning("%s: camera lost: %s", self.name, why)
        raise ConnectionError(f"{self.name}: camera lost: {why}")

    def _reopen(self, deadline: float) -> None:
        now = time.monotonic()
        if self._reconnect is None:
            if now < self._next_try_s:
                raise ConnectionError(f"{self.name}: camera lost ({self._lost_why}); next "
                                      f"reconnect in {self._next_try_s - now:.1f} s")
            self._reconnect = self._worker.submit(lambda job: self._open())
        job = self._reconnect
        if not job.done.wait(max(0.0, deadline - now)):
            raise ConnectionError(f"{self.name}: camera lost ({self._lost_why}); reconnecting")
        self._reconnect = None
        try:
            session = job.result()
            if session.name != self.name:
                self._worker.submit(lambda j: session.stop())
                raise ConnectionError(f"a different camera answers: {session.name}")
        except (ConnectionError, ValueError, self._glib.GError) as exc:
            self._next_try_s = time.monotonic() + self._backoff_s
            self._lost_why = str(getattr(exc, "message", exc))
            wait, self._backoff_s = self._backoff_s, min(2 * self._backoff_s,
                                                         self.settings.reconnect_max_s)
            raise ConnectionError(f"{self.name}: camera lost; reopening failed: "
                                  f"{self._lost_why}; next try in {wait:.1f} s") from None
        self._session, self.setup = session, session.setup
        log.warning("%s: camera reopened", self.name)

    def _frame(self, session: Session, buffer) -> Frame:
        pool, setup = session.pool, session.setup
        slot = pool.slot_of(buffer)
        frame_id = int(buffer.get_frame_id())
        status = buffer.get_status()
        if status != self._aravis.BufferStatus.SUCCESS:
            pool.requeue(slot)
            raise FrameError(f"{self.name}: frame {frame_id} incomplete: buffer status "
                             f"{status.value_nick}")
        x, y, w, h = setup.region
        got = (buffer.get_image_x(), buffer.get_image_y(), buffer.get_image_width(),
               buffer.get_image_height())
        if got != (x, y, w, h):
            pool.requeue(slot)
            raise FrameError(f"{self.name}: frame {frame_id} is region {list(got)}, not the "
                             f"{[x, y, w, h]} set")
        image = image_of(pool, slot, setup.pixel_format, setup.region, setup.frame_shape)
        stamp_ns = buffer.get_system_timestamp()
        delay = self._context.shared.get(DELAY_KEY)
        frame = Frame(image=image, index=self._index,
                      t_s=stamp_ns / 1e9 if stamp_ns else time.time(),
                      delay_us=float(delay) if isinstance(delay, (int, float)) else math.nan,
                      source=self.name, exposure_count=frame_id)
        self._index += 1
        return frame

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        session, self._session = self._session, None
        if session is not None:
            job = self._worker.submit(lambda j: session.stop())
            if not job.done.wait(CLOSE_TIMEOUT_S):
                log.warning("%s: the camera did not stop within %g s; it is freed when its "
                            "last call ends", self.name, CLOSE_TIMEOUT_S)
        self._worker.stop()
