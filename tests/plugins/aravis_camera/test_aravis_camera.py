"""The aravis camera against Aravis's simulated GigE Vision camera over loopback: real GVCP
control, real GVSP frames. The fake's test pattern is known exactly: pixel (x, y) of its region
is (x + y + frame id) mod 255 (Mono8; ×256 mod 65535 for Mono16), times
1 + gain + log10(exposure / 10 ms).

Every test that needs the fake lives in this one module: the fake owns UDP port 3956, and
xdist's --dist loadfile keeps one module on one worker (two modules ran two fakes at once)."""

from __future__ import annotations

import gc
import math
import sqlite3
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml
from aravis_fake import ADDRESS, SERIAL, VIEWS

from dropwatch.api import FrameError
from dropwatch.cli.main import main
from dropwatch.config import load_config
from dropwatch.plugin_host import build_registry, make_plugin_manager

NAME = f"Aravis-Fake-{SERIAL}"


def expected_mono8(frame, region) -> np.ndarray:
    """The fake's Mono8 pattern at full-frame coordinates, for the region's pixels."""
    x, y, w, h = region
    xs, ys = np.meshgrid(np.arange(w), np.arange(h))
    return ((xs + ys + frame.exposure_count) % 255).astype(np.uint8)


def next_id(frame_id: int) -> int:
    return frame_id % 65535 + 1  # GigE Vision 1 block ids are 16 bits, 0 is not used


@pytest.mark.parametrize("camera_id", [ADDRESS, NAME, SERIAL])
def test_opens_by_address_aravis_id_or_serial(open_camera, camera_id):
    camera = open_camera(camera_id=camera_id)
    assert camera.name == NAME
    assert camera.read_feature("DeviceID") == SERIAL  # the fake this test started


def test_a_camera_that_is_not_there_is_one_clear_line(registry, fake, open_camera):
    with pytest.raises(ConnectionError, match="cannot open camera NOPE") as info:
        open_camera(camera_id="NOPE")
    assert "\n" not in str(info.value)


def test_the_roi_covers_the_views_and_pixels_stay_in_full_frame_coordinates(open_camera):
    camera = open_camera()
    # the rows of both views, the columns from 0 to the right edge (zero copy, see buffers.py)
    assert camera.setup.region == (0, 100, 440, 260)
    assert [camera.read_feature(f) for f in ("OffsetX", "OffsetY", "Width", "Height")] == \
        ["0", "100", "440", "260"]
    frame = camera.grab(2.0)
    assert frame.image.shape == (360, 440) and frame.image.dtype == np.uint8
    x, y, w, h = camera.setup.region
    assert np.array_equal(frame.image[y:, x:], expected_mono8(frame, camera.setup.region))
    assert not frame.image[:y].any()  # above the region: the guard band, zeros
    for view in VIEWS:  # a view's pixel (u, v) is the sensor's pixel (u, v)
        rows, cols = view.slices()
        u, v = view.x_px + 7, view.y_px + 11
        assert frame.image[rows, cols][11, 7] == (u - x + v - y + frame.exposure_count) % 255


def test_an_explicit_roi_with_a_column_offset_is_placed_in_full_frame_coordinates(open_camera):
    camera = open_camera(roi_px=[8, 96, 448, 272])
    frame = camera.grab(2.0)
    assert frame.image.shape == (96 + 272, 8 + 448)
    assert np.array_equal(frame.image[96:, 8:], expected_mono8(frame, (8, 96, 448, 272)))
    assert not frame.image[:96].any() and not frame.image[:, :8].any()
    assert not np.shares_memory(frame.image, camera._session.pool.slots[0].memory)


def test_an_roi_that_misses_a_view_is_refused(registry, open_camera):
    with pytest.raises(ValueError, match=r"view mirror \[240, 120, 200, 240\] is outside roi_px"):
        open_camera(roi_px=[0, 0, 300, 400])


def test_exposure_and_gain_are_set_and_read_back_from_the_camera(open_camera):
    camera = open_camera(exposure_us=100_000.0, gain_raw=1)
    assert float(camera.read_feature("ExposureTimeAbs")) == 100_000.0
    assert camera.read_feature("GainRaw") == "1"
    assert camera.applied["exposure_us"] == 100_000.0 and camera.applied["gain_raw"] == 1
    frame = camera.grab(2.0)
    scale = 1 + 1 + math.log10(100_000 / 10_000)  # the fake's own brightness model: 3×
    x, y, _, _ = camera.setup.region
    raw = int(expected_mono8(frame, camera.setup.region)[5, 2])
    assert frame.image[y + 5, x + 2] == min(255, int(raw * scale))


def test_a_feature_the_camera_lacks_is_listed_not_fatal(open_camera, caplog):
    camera = open_camera(gain_db=3.0)  # the fake has GainRaw only, in its own units
    assert camera.refused == ("gain_db",)
    assert "use gain_raw" in caplog.text
    assert camera.grab(2.0).image.size


def test_out_of_range_values_and_formats_the_camera_lacks_are_errors(open_camera):
    with pytest.raises(ValueError, match=r"exposure_us: 1 is outside the camera's range"):
        open_camera(exposure_us=1.0)
    with pytest.raises(ValueError, match=r"pixel_format: .* does not offer Mono12; it offers "
                                         r"BayerBG8, .*Mono8, RGB8, Mono16"):
        open_camera(pixel_format="Mono12")


@pytest.mark.parametrize("fmt, dtype", [("Mono8", np.uint8), ("Mono16", np.uint16)])
def test_mono_frames_keep_their_depth(open_camera, fmt, dtype):
    camera = open_camera(pixel_format=fmt)
    assert camera.read_feature("PixelFormat") == fmt
    frame = camera.grab(2.0)
    x, y, w, h = camera.setup.region
    assert frame.image.dtype == dtype and frame.image.ndim == 2
    expected = expected_mono8(frame, camera.setup.region).astype(np.int64)
    if fmt == "Mono16":
        xs, ys = np.meshgrid(np.arange(w), np.arange(h))
        expected = (256 * (xs + ys + frame.exposure_count)) % 65535
        assert frame.image.max() > 255
    assert np.array_equal(frame.image[y:], expected)


def test_a_bayer_frame_comes_back_as_2d_luminance(open_camera):
    camera = open_camera(pixel_format="BayerRG8")
    assert camera.read_feature("PixelFormat") == "BayerRG8"
    frame = camera.grab(2.0)
    _, y, _, _ = camera.setup.region
    image = frame.image[y:].astype(int)
    assert frame.image.ndim == 2 and frame.image.dtype == np.uint8
    assert not frame.image.flags.writeable
    # the fake mosaics a jet colour map of its ramp, so the luminance is constant along the
    # ramp's diagonals (x + y fixed) though the colour sites differ there, and changes across
    along = np.abs(image[1:, :-1] - image[:-1, 1:])
    assert np.median(along) <= 2
    assert image[10].std() > 20
    assert not np.shares_memory(frame.image, camera._session.pool.slots[0].memory)


def test_software_trigger_grabs_give_successive_exposure_counts(open_camera):
    camera = open_camera(shared={"strobe.delay_us": 400.0})
    frames = [camera.grab(2.0) for _ in range(6)]
    ids = [f.exposure_count for f in frames]
    assert all(b == next_id(a) for a, b in zip(ids, ids[1:])), ids
    assert [f.index for f in frames] == list(range(6))
    assert all(f.delay_us == 400.0 and f.source == NAME for f in frames)
    assert abs(frames[-1].t_s - time.time()) < 5 and frames[0].t_s < frames[-1].t_s


def test_hardware_trigger_sets_the_genicam_features_and_times_out_without_a_pulse(open_camera):
    camera = open_camera(trigger="hardware", trigger_line="Line0",
                         trigger_activation="RisingEdge")
    assert [camera.read_feature(f) for f in ("TriggerSelector", "TriggerMode", "TriggerSource",
                                             "TriggerActivation")] == \
        ["FrameStart", "On", "Line0", "RisingEdge"]
    t0 = time.monotonic()
    with pytest.raises(TimeoutError, match=r"no frame within 0.3 s \(is trigger_line wired"):
        camera.grab(0.3)
    assert 0.3 <= time.monotonic() - t0 < 0.6


def test_a_trigger_the_camera_cannot_do_names_the_setting_and_the_choices(open_camera):
    with pytest.raises(ValueError, match=r"trigger_line: Line1 is not a TriggerSource of the "
                                         r"camera; it offers Line0, Software"):
        open_camera(trigger="hardware")  # Line1, the default, is not on the fake
    with pytest.raises(ValueError, match=r"trigger_activation: .* FallingEdge; it offers "
                                         r"RisingEdge"):
        open_camera(trigger="hardware", trigger_line="Line0", trigger_activation="FallingEdge")


def test_free_run_turns_the_trigger_off(open_camera):
    camera = open_camera(trigger="free_run", frame_rate_hz=200.0)
    assert camera.read_feature("TriggerMode") == "Off"
    a, b = camera.grab(2.0), camera.grab(2.0)
    assert b.exposure_count != a.exposure_count


def test_frames_are_zero_copy_read_only_and_never_change_after_later_grabs(open_camera):
    camera = open_camera(buffers=4)
    pool = camera._session.pool
    first = camera.grab(2.0)
    # the image is the buffer Aravis wrote into: the same memory, not a copy of it
    assert any(np.shares_memory(first.image, s.memory) for s in pool.slots)
    assert not first.image.flags.writeable
    with pytest.raises(ValueError):
        first.image[0, 0] = 1
    kept = first.image.copy()
    window = first.image[200:220, 30:60]  # a detector's slice keeps the buffer leased
    del first
    gc.collect()
    assert pool.leased == 1
    later = [camera.grab(2.0) for _ in range(8)]  # the pool cycles many times meanwhile
    assert np.array_equal(window, kept[200:220, 30:60])
    assert all(not np.array_equal(f.image, kept) for f in later)
    # holding 8 frames of 4 buffers: the extra ones are copies, the stream never starves
    assert sum(any(np.shares_memory(f.image, s.memory) for s in pool.slots) for f in later) <= 2
    del window, later
    gc.collect()
    assert pool.leased == 0
    ids = [camera.grab(2.0).exposure_count for _ in range(3)]
    assert ids[1] == next_id(ids[0]) and ids[2] == next_id(ids[1])


def test_a_killed_camera_is_a_connection_error_and_comes_back(open_camera, fake):
    camera = open_camera()
    camera.grab(2.0)
    fake.kill()
    t0 = time.monotonic()
    with pytest.raises(ConnectionError, match=f"{NAME}: .*(TriggerSoftware|camera lost)"):
        for _ in range(3):  # the first grab may already find the trigger unanswered
            camera.grab(1.0)
    assert time.monotonic() - t0 < 3 * 1.0 + 0.5
    t0 = time.monotonic()
    with pytest.raises(ConnectionError):
        camera.grab(0.5)  # reopening a camera that is not there: no longer than the timeout
    assert time.monotonic() - t0 < 0.5 + 0.3
    fake.start()
    deadline, frame = time.monotonic() + 20, None
    while frame is None and time.monotonic() < deadline:
        try:
            frame = camera.grab(1.0)
        except (ConnectionError, TimeoutError):
            time.sleep(0.1)
    assert frame is not None, "the camera did not come back"
    assert np.array_equal(frame.image[100:], expected_mono8(frame, camera.setup.region))
    assert camera.read_feature("TriggerSource") == "Software"  # set up again


def test_close_is_idempotent_and_a_closed_camera_refuses_to_grab(open_camera):
    camera = open_camera()
    frame = camera.grab(2.0)
    camera.close()
    camera.close()
    with pytest.raises(RuntimeError, match="closed"):
        camera.grab(1.0)
    assert frame.image[150, 20] == (20 + 50 + frame.exposure_count) % 255  # still readable
    again = open_camera()  # the camera was released: another client can take control
    assert again.grab(2.0).image.size


def test_an_incomplete_frame_is_a_frame_error_naming_the_status(open_camera, monkeypatch):
    camera = open_camera()
    session = camera._session
    aravis = camera._aravis

    real = session.stream.timeout_pop_buffer

    class Incomplete:  # one popped buffer whose status is not SUCCESS, as a lost packet makes
        def __init__(self, buffer):
            self.buffer = buffer

        def __getattr__(self, name):
            return getattr(self.buffer, name)

        def get_status(self):
            return aravis.BufferStatus.MISSING_PACKETS

    monkeypatch.setattr(session.stream, "timeout_pop_buffer", lambda t: Incomplete(real(t)))
    monkeypatch.setattr(session.pool, "slot_of", lambda b, f=session.pool.slot_of:
                        f(getattr(b, "buffer", b)))
    with pytest.raises(FrameError, match=r"incomplete: buffer status missing-packets"):
        camera.grab(2.0)
    monkeypatch.undo()
    frames = [camera.grab(2.0) for _ in range(5)]  # the buffer went back: none is lost
    assert len({id(f.image.base.slot) for f in frames[:2]}) == 2


def test_without_pygobject_the_factory_says_what_to_install(registry, monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "gi", None)  # as if PyGObject were not installed
    reg = registry.get("camera", "aravis")
    from dropwatch.api import Polarity, RigContext
    context = RigContext(polarity=Polarity.DARK, views=VIEWS, config_dir=tmp_path)
    with pytest.raises(ImportError) as info:
        reg.factory(reg.settings.model_validate({}), context)
    text = str(info.value)
    assert "\n" not in text and "PyGObject" in text
    assert "pip install 'dropwatch[aravis]'" in text and "apt install gir1.2-aravis-0.8" in text
    assert "libgirepository1.0-dev" in text


def test_settings_are_checked_before_any_camera_is_opened(registry):
    reg = registry.get("camera", "aravis")
    with pytest.raises(ValueError, match="gain_db or gain_raw"):
        reg.settings.model_validate({"gain_db": 1.0, "gain_raw": 1})
    with pytest.raises(ValueError, match="pixel_format"):
        reg.settings.model_validate({"pixel_format": "Mono10p"})


# --- `dropwatch run configs/aravis-fake.yaml` end to end through the CLI: every cycle is
# monitored and recorded (the fake shows no droplet, so every detection is `none`, and no frame
# is missing) -------------------------------------------------------------------------------
def placeholder_calibration(repo_root, out):
    """A calibration the aravis-fake rig accepts: the simulated rig's (same views; one frame per
    point, the quick way), relabelled with the rig's name and fingerprint. The fake's frames
    have no droplet to calibrate on."""
    config = repo_root / "configs" / "aravis-fake.yaml"
    sim_config = yaml.safe_load((repo_root / "configs" / "sim.yaml").read_text())
    sim_config["calibration"].update(frames_per_point=1, model="dlt")
    (out.parent / "sim.yaml").write_text(yaml.safe_dump(sim_config))
    sim = out.parent / "sim-cal.yaml"
    assert main(["calibrate", str(out.parent / "sim.yaml"), "--out", str(sim)]) == 0
    doc = yaml.safe_load(sim.read_text())
    rig = load_config(config, build_registry(make_plugin_manager()))
    doc["rig"] = {"name": rig.core.rig.name, "fingerprint": rig.rig_fingerprint()}
    out.write_text(yaml.safe_dump(doc))
    return config


def test_dropwatch_run_on_the_fake_camera_records_every_cycle(fake, repo_root, tmp_path):
    cal = tmp_path / "aravis-fake.calibration.yaml"
    config = placeholder_calibration(repo_root, cal)
    proc = subprocess.run([sys.executable, "-m", "dropwatch", "run", str(config), "--cycles",
                           "20", "--calibration", str(cal)], cwd=tmp_path, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    db = sqlite3.connect(tmp_path / "dropwatch-aravis-fake.sqlite")
    assert db.execute("SELECT COUNT(*) FROM cycles").fetchone()[0] == 20
    rows = db.execute("SELECT status, frame_index FROM droplets").fetchall()
    assert len(rows) == 40
    # the ramp has no droplet: none in both views (missing) or a blob at its wrap (undetected)
    assert {r[0] for r in rows} <= {"missing", "undetected"} and "missing" in {r[0] for r in rows}
    assert sorted(r[1] for r in rows) == list(range(40))  # every grab brought a frame
    kinds = {k for (k,) in db.execute("SELECT kind FROM events")}
    assert "camera_fault" not in kinds
