"""The opencv camera built through the real plugin host, reading real files written by OpenCV:
FFV1 (lossless) and MJPG (lossy) AVI videos, and 8- and 16-bit PNG sequences."""

from __future__ import annotations

import logging
import math
import threading
from pathlib import Path

import cv2
import numpy as np
import pytest
from image_bombs import declaring_png
from pydantic import ValidationError

from dropwatch import RigContext
from dropwatch.plugin_host import build_registry, make_plugin_manager
from dropwatch.storage.datasets import FrameError
from dropwatch.types import Polarity, ViewRect
from dropwatch_plugins.opencv_camera import EndOfStream, OpenCVCamera

W, H, N = 96, 64, 8
VIEWS = (ViewRect("real", 0, 0, 48, 64), ViewRect("mirror", 48, 0, 48, 64))


@pytest.fixture(scope="module")
def registry():
    return build_registry(make_plugin_manager())


def scene(i: int) -> np.ndarray:
    """Frame i: grey 200 ground, a dark disk at a known place, i encoded in an 8×8 block."""
    img = np.full((H, W), 200, np.uint8)
    cv2.circle(img, (20 + 6 * i, 32), 7, 40, -1)
    img[:8, -8:] = 10 + 25 * i
    return img


def disk_centre(img: np.ndarray) -> tuple[float, float]:
    ys, xs = np.nonzero(img[:, :W - 8] < 120)
    return float(xs.mean()), float(ys.mean())


def write_video(path: Path, fourcc: str, frames, colour=True) -> Path:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), 10, (W, H), colour)
    assert writer.isOpened(), f"{fourcc} cannot be written here"
    for f in frames:
        writer.write(cv2.cvtColor(f, cv2.COLOR_GRAY2BGR) if colour and f.ndim == 2 else f)
    writer.release()
    return path


def build(registry, folder: Path, shared=None, views=VIEWS, **settings):
    reg = registry.get("camera", "opencv")
    context = RigContext(polarity=Polarity.DARK, views=views, config_dir=folder, shared=shared)
    return reg.factory(reg.settings.model_validate(settings), context)


@pytest.mark.parametrize("fourcc, grey_tol, centre_tol_px", [("FFV1", 0, 0.0), ("MJPG", 12, 0.3)])
def test_a_video_file_comes_back_in_order_as_grayscale(registry, tmp_path, fourcc, grey_tol,
                                                       centre_tol_px):
    write_video(tmp_path / "drops.avi", fourcc, [scene(i) for i in range(N)])
    camera = build(registry, tmp_path, source="drops.avi")
    frames = [camera.grab(1.0) for _ in range(N)]
    for i, frame in enumerate(frames):
        assert frame.index == i and frame.source.endswith(f"drops.avi#{i}")
        assert frame.image.dtype == np.uint8 and frame.image.shape == (H, W)
        assert not frame.image.flags.writeable
        assert abs(int(np.median(frame.image[:8, -8:])) - (10 + 25 * i)) <= grey_tol
        assert np.abs(frame.image.astype(int) - scene(i)).mean() <= grey_tol / 4 + 1e-9
        assert disk_centre(frame.image) == pytest.approx(disk_centre(scene(i)),
                                                         abs=centre_tol_px + 1e-9)
        assert math.isnan(frame.delay_us) and frame.stage_um is None
    with pytest.raises(EndOfStream, match=f"drops.avi: end of the file after {N} frames"):
        camera.grab(1.0)
    camera.close()


def test_loop_starts_the_file_again(registry, tmp_path):
    write_video(tmp_path / "v.avi", "FFV1", [scene(i) for i in range(3)])
    camera = build(registry, tmp_path, source="v.avi", loop=True)
    codes = [int(camera.grab(1.0).image[0, -1]) for _ in range(7)]
    assert codes == [10 + 25 * i for i in (0, 1, 2, 0, 1, 2, 0)]


def test_colour_frames_become_luminance_or_one_channel(registry, tmp_path):
    bgr = np.zeros((H, W, 3), np.uint8)
    bgr[:] = (30, 120, 210)  # B, G, R
    write_video(tmp_path / "c.avi", "FFV1", [bgr])
    expected = {"luminance": round(0.114 * 30 + 0.587 * 120 + 0.299 * 210), "blue": 30,
                "green": 120, "red": 210}
    for channel, value in expected.items():
        image = build(registry, tmp_path, source="c.avi", channel=channel).grab(1.0).image
        assert image.ndim == 2 and abs(int(image[5, 5]) - value) <= 1, channel


def test_a_16_bit_gray_video_keeps_its_depth_with_convert_rgb_false(registry, tmp_path):
    path = str(tmp_path / "g16.avi")
    writer = cv2.VideoWriter(path, cv2.CAP_FFMPEG, cv2.VideoWriter_fourcc(*"FFV1"), 10, (W, H),
                             [cv2.VIDEOWRITER_PROP_DEPTH, cv2.CV_16U,
                              cv2.VIDEOWRITER_PROP_IS_COLOR, 0])
    assert writer.isOpened()
    for i in range(2):
        writer.write(np.full((H, W), 1000 * i + 7, np.uint16))
    writer.release()
    camera = build(registry, tmp_path, source="g16.avi", convert_rgb=False)
    assert [int(camera.grab(1.0).image[3, 3]) for _ in range(2)] == [7, 1007]


@pytest.mark.parametrize("dtype, scale", [(np.uint8, 1), (np.uint16, 257)])
def test_an_image_sequence_keeps_the_files_depth(registry, tmp_path, dtype, scale):
    (tmp_path / "frames").mkdir()
    for i in range(4):
        cv2.imwrite(str(tmp_path / "frames" / f"{i:05d}.png"), scene(i).astype(dtype) * scale)
    camera = build(registry, tmp_path, source="frames/%05d.png")
    for i in range(4):
        frame = camera.grab(1.0)
        assert frame.image.dtype == dtype and frame.source.endswith(f"%05d.png#{i}")
        assert np.array_equal(frame.image, scene(i).astype(dtype) * scale)
    with pytest.raises(EndOfStream, match="end of the sequence after 4 frames"):
        camera.grab(1.0)


def test_a_corrupt_file_in_a_sequence_costs_one_frame(registry, tmp_path):
    for i in range(4):
        cv2.imwrite(str(tmp_path / f"f{i:03d}.png"), scene(i))
    (tmp_path / "f002.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"\x00" * 40)
    camera = build(registry, tmp_path, source="f%03d.png")
    assert [int(camera.grab(1.0).image[0, -1]) for _ in range(2)] == [10, 35]
    # its header is corrupt: refused before OpenCV decodes it
    with pytest.raises(FrameError, match=r"f%03d\.png: frame 2 of 4: .*f002\.png: corrupt"):
        camera.grab(1.0)
    assert int(camera.grab(1.0).image[0, -1]) == 85


def test_a_sequence_file_declaring_a_huge_frame_costs_that_frame_undecoded(registry, tmp_path,
                                                                           monkeypatch):
    """A 2 MB PNG declaring 20000² px once decoded to ~400 MB inside VideoCapture: its header
    is checked first (issue 15, item 4), and the sequence goes on after it."""
    monkeypatch.delenv("DROPWATCH_MAX_FRAME_MB", raising=False)
    for i in range(3):
        cv2.imwrite(str(tmp_path / f"f{i:03d}.png"), scene(i))
    declaring_png(tmp_path / "f001.png", 20000, 20000, 8, 0)
    camera = build(registry, tmp_path, source="f%03d.png")
    assert int(camera.grab(1.0).image[0, -1]) == 10
    with pytest.raises(FrameError, match=r"f%03d\.png: frame 1 of 3: .*f001\.png: PNG declares "
                       r"20000×20000 px, 1 channel of 8 bits: 400 MB decoded, over the 256 MB"):
        camera.grab(1.0)
    assert int(camera.grab(1.0).image[0, -1]) == 60


def test_a_truncated_video_names_the_first_frame_it_lost(registry, tmp_path):
    data = write_video(tmp_path / "full.avi", "FFV1", [scene(i) for i in range(N)]).read_bytes()
    (tmp_path / "cut.avi").write_bytes(data[:len(data) * 85 // 100])  # the header (~5 kB) stays
    camera = build(registry, tmp_path, source="cut.avi")
    good = 0
    with pytest.raises(FrameError, match=rf"cut\.avi: frame \d of {N} cannot be decoded") as exc:
        while True:
            camera.grab(1.0)
            good += 1
    assert 0 < good < N and f"frame {good} of" in str(exc.value)


def test_unreadable_sources_are_clear_start_up_errors(registry, tmp_path):
    (tmp_path / "junk.avi").write_bytes(np.random.default_rng(0).bytes(4096))
    with pytest.raises(OSError, match=r"junk\.avi: cannot open: not a video"):
        build(registry, tmp_path, source="junk.avi")
    with pytest.raises(FileNotFoundError, match=r"missing\.avi: video file not found"):
        build(registry, tmp_path, source="missing.avi")
    with pytest.raises(OSError, match=r"%05d\.png: cannot open"):
        build(registry, tmp_path, source="none/%05d.png")


def test_refused_properties_are_reported_not_fatal(registry, tmp_path, caplog):
    write_video(tmp_path / "v.avi", "FFV1", [scene(0)])
    with caplog.at_level(logging.WARNING, "dropwatch_plugins.opencv_camera"):
        camera = build(registry, tmp_path, source="v.avi", exposure=5, gain=2,
                       properties={"auto_exposure": 1})
    assert camera.refused == ("properties.AUTO_EXPOSURE", "exposure", "gain")
    assert "FFMPEG backend refused properties.AUTO_EXPOSURE, exposure, gain" in caplog.text
    assert camera.grab(1.0).image.shape == (H, W)


def test_unknown_property_names_are_config_errors(registry):
    with pytest.raises(ValidationError, match="EXPOSURE_TIME: not an OpenCV capture property"):
        registry.get("camera", "opencv").settings(source=0, properties={"EXPOSURE_TIME": 1})


def test_delay_comes_from_the_strobe_through_context_shared(registry, tmp_path):
    write_video(tmp_path / "v.avi", "FFV1", [scene(0), scene(1)])
    shared = {"strobe.delay_us": 400.0}
    camera = build(registry, tmp_path, shared=shared, source="v.avi")
    assert camera.grab(1.0).delay_us == 400.0
    shared["strobe.delay_us"] = 700.0
    assert camera.grab(1.0).delay_us == 700.0


def test_views_past_the_frame_edge_are_a_frame_error(registry, tmp_path):
    write_video(tmp_path / "v.avi", "FFV1", [scene(0)])
    camera = build(registry, tmp_path, views=(ViewRect("real", 0, 0, W + 1, H),), source="v.avi")
    with pytest.raises(FrameError, match=r"frame 0: frame is 96×64 px but view real"):
        camera.grab(1.0)


# --- live devices: a fake capture, since CI has no camera -----------------------------------


class FakeDevice:
    """A capture whose read waits for ``trigger`` (as a V4L2 camera waits for its trigger)."""

    def __init__(self, fail=False):
        self.trigger, self.fail, self.reads, self.released = threading.Semaphore(0), fail, 0, False
        self.sets = []

    def isOpened(self):
        return True

    def getBackendName(self):
        return "FAKE"

    def set(self, prop, value):
        self.sets.append((prop, value))
        return True

    def get(self, prop):
        return dict(self.sets).get(prop, -1.0)

    def read(self):
        if self.fail:
            return False, None
        self.trigger.acquire()
        self.reads += 1
        return True, np.full((H, W, 3), self.reads, np.uint8)

    def release(self):
        self.released = True


def fake_camera(registry, device, opened, **settings):
    reg = registry.get("camera", "opencv")
    context = RigContext(polarity=Polarity.DARK, views=VIEWS, config_dir=Path("."))

    def open_capture(source, api):
        opened.append((source, api))
        return device

    return OpenCVCamera(reg.settings(source=0, **settings), context, open_capture=open_capture)


def test_no_frame_is_a_timeout_and_the_late_frame_is_thrown_away(registry):
    device, opened = FakeDevice(), []
    camera = fake_camera(registry, device, opened)
    with pytest.raises(TimeoutError, match="camera 0: no frame within 0.1 s"):
        camera.grab(0.1)
    device.trigger.release()  # the late frame of the abandoned read (frame 1): stale
    device.trigger.release()
    frame = camera.grab(1.0)
    assert int(frame.image[0, 0]) == 2 and frame.source == "camera 0" and frame.index == 0
    camera.close()
    assert device.released


def test_a_device_that_stops_delivering_is_a_link_error_and_is_reopened(registry):
    device, opened = FakeDevice(fail=True), []
    camera = fake_camera(registry, device, opened, exposure=20)
    with pytest.raises(ConnectionError, match="no frame from the device"):
        camera.grab(1.0)
    device.fail = False
    device.trigger.release()
    assert camera.grab(1.0).image.shape == (H, W)
    assert len(opened) == 2 and device.released
    assert device.sets == [(cv2.CAP_PROP_EXPOSURE, 20.0)] * 2  # set again on the reopened one


def test_a_bayer_mosaic_sequence_becomes_the_scenes_luminance(registry, tmp_path):
    # an RG (RGGB) sensor seeing a uniform colour: R, G and B pixels in their places
    bgr = np.zeros((H, W, 3), np.uint8)
    bgr[:] = (30, 120, 210)
    raw = np.empty((H, W), np.uint8)
    raw[0::2, 0::2], raw[1::2, 1::2] = 210, 30
    raw[0::2, 1::2] = raw[1::2, 0::2] = 120
    cv2.imwrite(str(tmp_path / "raw000.png"), raw)
    image = build(registry, tmp_path, source="raw%03d.png", bayer="RG").grab(1.0).image
    expected = int(cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)[0, 0])
    assert image.shape == (H, W) and abs(int(image[H // 2, W // 2]) - expected) <= 1
    write_video(tmp_path / "c.avi", "FFV1", [bgr])  # decoded as 3-channel BGR: not a mosaic
    with pytest.raises(FrameError, match=r"c\.avi frame 0: a Bayer mosaic has one channel"):
        build(registry, tmp_path, source="c.avi", bayer="RG").grab(1.0)
