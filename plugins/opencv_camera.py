"""The ``opencv`` camera: frames through ``cv2.VideoCapture`` from a camera device, a network
stream, a video file or an image sequence (``frames/%05d.png``).

Capture properties are asked for with ``cap.set``; what the backend refuses (``set`` returns
False, as every property of a file does) is logged and kept in ``camera.refused``, not fatal.
Files end with :class:`EndOfStream` (or start again with ``loop``); a frame the file lists but
that cannot be decoded raises :class:`~dropwatch.api.FrameError` naming the source and the
frame number, and the next grab goes on with the frame after it.

The strobe delay: a camera cannot see it. ``Frame.delay_us`` is ``context.shared[DELAY_KEY]``
when the strobe plugin publishes its timing there, else NaN.
"""

from __future__ import annotations

import logging
import math
import re
import time
from pathlib import Path
from typing import Literal

import cv2
from pydantic import Field, field_validator

from dropwatch.api import (BAYER_PATTERNS, Frame, FrameError, Registration, RigContext, Settings,
                           check_frame_file, hookimpl, to_luminance)

from .device_thread import Worker

log = logging.getLogger(__name__)

DELAY_KEY = "strobe.delay_us"  # proposed core convention: the strobe's current delay, µs
BACKENDS = {"auto": None, "any": cv2.CAP_ANY, "v4l2": cv2.CAP_V4L2, "ffmpeg": cv2.CAP_FFMPEG,
            "images": cv2.CAP_IMAGES, "gstreamer": cv2.CAP_GSTREAMER, "dshow": cv2.CAP_DSHOW,
            "msmf": cv2.CAP_MSMF, "avfoundation": cv2.CAP_AVFOUNDATION}
NAMED_PROPERTIES = {"width_px": "FRAME_WIDTH", "height_px": "FRAME_HEIGHT", "fps": "FPS",
                    "exposure": "EXPOSURE", "gain": "GAIN"}
CLOSE_TIMEOUT_S = 2.0


class EndOfStream(EOFError):
    """A file or image sequence has no more frames."""


class OpenCVCameraSettings(Settings):
    source: int | str = Field(description="Camera device index (0), device path (/dev/video0), "
                              "stream URL, video file, or image sequence pattern "
                              "(frames/%05d.png, numbered from 0 or 1); relative to the config.")
    backend: Literal[tuple(BACKENDS)] = Field(  # type: ignore[valid-type]
        "auto", description="OpenCV capture backend; auto: images for a pattern (keeps 16-bit "
        "frames), else OpenCV's choice.")
    width_px: int | None = Field(None, ge=1, description="Frame width to ask for, px.")
    height_px: int | None = Field(None, ge=1, description="Frame height to ask for, px.")
    fps: float | None = Field(None, gt=0, description="Frame rate to ask for, 1/s.")
    exposure: float | None = Field(None, description="Exposure, in the backend's own unit "
                                   "(V4L2: 100 µs steps; DirectShow: log2 seconds).")
    gain: float | None = Field(None, description="Gain, in the backend's own unit.")
    properties: dict[str, float] = Field(
        default_factory=dict, description="Other capture properties by OpenCV name without "
        "CAP_PROP_, e.g. {AUTO_EXPOSURE: 1, BUFFERSIZE: 1}; set before the ones above.")
    channel: Literal["luminance", "red", "green", "blue"] = Field(
        "luminance", description="How colour frames become grayscale: BT.601 luminance or one "
        "channel.")
    bayer: Literal[BAYER_PATTERNS] | None = Field(  # type: ignore[valid-type]
        None, description="The camera gives raw Bayer mosaics with this pattern (the first "
        "row's first two pixels: RG, BG, GB, GR; use with convert_rgb: false): demosaiced to "
        "luminance. None: grey or colour frames.")
    convert_rgb: bool = Field(True, description="false: take the decoder's own pixel format "
                              "(GRAY8/GRAY16 video, mono cameras) instead of BGR 8-bit.")
    loop: bool = Field(False, description="Start a file or sequence again at its end.")

    @field_validator("properties")
    @classmethod
    def _known_properties(cls, props: dict[str, float]) -> dict[str, float]:
        out = {}
        for name, value in props.items():
            key = name.upper().removeprefix("CAP_PROP_")
            if not hasattr(cv2, f"CAP_PROP_{key}"):
                raise ValueError(f"{name}: not an OpenCV capture property (cv2.CAP_PROP_{key})")
            out[key] = value
        return out


class OpenCVCamera:
    def __init__(self, settings: OpenCVCameraSettings, context: RigContext,
                 open_capture=cv2.VideoCapture) -> None:
        self.settings, self._context, self._open_capture = settings, context, open_capture
        self.source, self.kind, self.name = _resolve(settings.source, Path(context.config_dir))
        # A sequence's first file number: OpenCV numbers from 0 or 1 (found once, not per grab)
        self._first = (0 if Path(self.source % 0).exists() else 1) \
            if self.kind == "sequence" else 0
        api = BACKENDS[settings.backend]
        self._api = (cv2.CAP_IMAGES if self.kind == "sequence" else cv2.CAP_ANY) \
            if api is None else api
        self._cap = self._open()
        self.backend = self._cap.getBackendName()
        self.refused = self._apply_properties()
        self._frames = int(self._cap.get(cv2.CAP_PROP_FRAME_COUNT)) if self.kind in (
            "file", "sequence") else 0  # 0: unknown
        self._pos = 0  # file frame the next read returns
        self._reopen = False
        self._reader = Worker(f"opencv-{self.name}")
        self._pending = None  # a read that outlived its grab's timeout
        self._index = 0
        self._closed = False

    def _open(self):
        cap = self._open_capture(self.source, self._api)
        if not cap.isOpened():
            why = {"device": "no such camera, or it is busy",
                   "stream": "cannot connect or decode the stream"}.get(
                self.kind, "not a video or image sequence OpenCV can decode")
            raise OSError(f"{self.name}: cannot open: {why}")
        return cap

    def _apply_properties(self) -> tuple[str, ...]:
        s = self.settings
        wanted = [(f"properties.{k}", k, v) for k, v in s.properties.items()]
        if not s.convert_rgb and self.kind != "sequence":  # the images backend never converts
            wanted.insert(0, ("convert_rgb", "CONVERT_RGB", 0.0))
        wanted += [(opt, prop, getattr(s, opt)) for opt, prop in NAMED_PROPERTIES.items()
                   if getattr(s, opt) is not None]
        refused = []
        for option, prop, value in wanted:
            code = getattr(cv2, f"CAP_PROP_{prop}")
            if not self._cap.set(code, float(value)):
                refused.append(option)
                continue
            got = self._cap.get(code)
            if not math.isclose(got, value, rel_tol=1e-6, abs_tol=1e-9):
                log.info("%s: asked %s=%g, the backend reports %g", self.name, option, value, got)
        if refused:
            log.warning("%s: the %s backend refused %s; going on without", self.name,
                        self.backend, ", ".join(refused))
        return tuple(refused)

    def grab(self, timeout_s: float) -> Frame:
        if self._closed:
            raise RuntimeError(f"{self.name}: camera is closed")
        deadline = time.monotonic() + timeout_s
        if self._pending is not None:  # the capture is still busy with an abandoned read
            if not self._pending.done.wait(max(0.0, deadline - time.monotonic())):
                raise TimeoutError(f"{self.name}: an earlier read is still blocked after "
                                   f"{timeout_s:g} s")
            self._pending = None  # its frame is stale: thrown away
        job = self._reader.submit(lambda job: self._read())
        if not job.done.wait(max(0.0, deadline - time.monotonic())):
            self._pending = job
            raise TimeoutError(f"{self.name}: no frame within {timeout_s:g} s")
        image, pos, t_s = job.result()
        delay = self._context.shared.get(DELAY_KEY)
        frame = Frame(image=image, index=self._index, t_s=t_s,
                      delay_us=float(delay) if isinstance(delay, (int, float)) else math.nan,
                      source=self.name if pos is None else f"{self.name}#{pos}")
        self._index += 1
        return frame

    def _read(self):
        """One frame as (image, file frame number or None, wall time); on the reader thread."""
        if self._reopen:
            self._cap.release()
            self._cap, self._reopen, self._pos = self._open(), False, 0
            if self.kind in ("device", "stream"):  # a reopened camera starts from its defaults
                self.refused = self._apply_properties()
        pos = self._pos
        if self.kind == "sequence" and self.backend == "CV_IMAGES":
            self._check_file(pos)
        ok, raw = self._cap.read()
        if ok and raw is not None:
            self._pos += 1
            live = self.kind in ("device", "stream")
            return self._checked(raw, pos), None if live else pos, time.time()
        if self.kind in ("device", "stream"):
            self._reopen = True  # an unplugged camera or dropped stream: try again next grab
            raise ConnectionError(f"{self.name}: no frame from the {self.kind} (disconnected?)")
        if pos < self._frames:  # listed by the container or the files, but not decodable
            self._pos += 1
            if self.backend == "CV_IMAGES":  # it does not step past a bad file by itself
                self._cap.set(cv2.CAP_PROP_POS_FRAMES, self._pos)
            raise FrameError(f"{self.name}: frame {pos} of {self._frames} cannot be decoded "
                             "(corrupt or truncated file)")
        if self.settings.loop and pos > 0:
            self._reopen = True
            return self._read()
        end = f"end of the {self.kind} after {pos} frames"
        raise EndOfStream(f"{self.name}: {end}" + ("" if self.settings.loop else
                                                   " (loop: true starts it again)"))

    def _check_file(self, pos: int) -> None:
        """The sequence's next file, checked before OpenCV decodes it: a file that declares a
        frame over the size limit (a few kB can declare gigabytes) costs its frame only."""
        path = Path(self.source % (self._first + pos))
        if not path.exists() and pos >= self._frames:
            return  # past the end: read() says so
        try:
            check_frame_file(path)
        except FrameError as exc:
            self._pos += 1
            self._cap.set(cv2.CAP_PROP_POS_FRAMES, self._pos)  # step past it, as read() would
            raise FrameError(f"{self.name}: frame {pos} of {self._frames}: {exc}") from None

    def _checked(self, raw, pos: int):
        where = f"{self.name} frame {pos}"
        image = to_luminance(raw, where, channel=self.settings.channel,
                             bayer=self.settings.bayer)
        h, w = image.shape
        for v in self._context.views:
            if v.x_px + v.w_px > w or v.y_px + v.h_px > h:
                raise FrameError(f"{where}: frame is {w}×{h} px but view {v.name} "
                                 f"{[v.x_px, v.y_px, v.w_px, v.h_px]} extends past it")
        image.flags.writeable = False  # Frame.image must not change once returned
        return image

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        job = self._reader.submit(lambda job: self._cap.release())
        if not job.done.wait(CLOSE_TIMEOUT_S):
            log.warning("%s: a read is still blocked; the capture is released when it ends",
                        self.name)
        self._reader.stop()


def _resolve(source: int | str, config_dir: Path) -> tuple[int | str, str, str]:
    """(what to open, kind, name for messages); kind: device, stream, file or sequence."""
    if isinstance(source, int):
        return source, "device", f"camera {source}"
    if "://" in source:
        return source, "stream", re.sub(r"//[^/@]*@", "//", source)  # no password in logs
    if source.startswith("/dev/"):
        return source, "device", source
    path = Path(source) if Path(source).is_absolute() else config_dir / source
    if "%" in source:
        return str(path), "sequence", str(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: video file not found")
    return str(path), "file", str(path)


@hookimpl
def dropwatch_cameras():
    yield Registration("opencv", OpenCVCamera, OpenCVCameraSettings,
                       "Any camera, stream, video file or image sequence OpenCV can open.")
