"""The ``fast`` detector on frames of the simulated rig: window mode (tracking windows) and cold
mode (full views) against the sim's exact centres, statuses, satellites, odd input, settings.

Speed is not asserted here (the benchmarks do that). Accuracy bounds are the measured errors on
these frames with headroom: on 20 default frames per case (nozzle in view, a satellite behind
every droplet, vignetting, shot and read noise, defocused darker mirror view) the detector
measured mean / max errors of about 0.005 / 0.02 px (direct) and 0.01 / 0.03 px (mirror).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dropwatch import RigContext
from dropwatch.monitor.tracking import window_views
from dropwatch.types import DetectStatus, Polarity, ViewRect
from dropwatch_plugins.detectors.fast import FastDetector, FastDetectorSettings

from .conftest import VIEWS, centre_error_px

POLARITIES = [Polarity.DARK, Polarity.BRIGHT]
NO_SATELLITES = {"satellite_probability": 0.0}
N_FRAMES = 20
# mean and max error bounds, px: (direct, mirror)
MEAN_PX = {"real": 0.015, "mirror": 0.025}
MAX_PX = {"real": 0.04, "mirror": 0.06}


def context(polarity: Polarity = Polarity.DARK) -> RigContext:
    return RigContext(polarity=polarity, views=VIEWS, config_dir=Path("."))


def fast(settings: FastDetectorSettings | None = None, polarity: Polarity = Polarity.DARK,
         views: bool = True) -> FastDetector:
    """A detector that knows the rig's views (as one built by the host does), or not."""
    return FastDetector(settings, context(polarity) if views else None)


def by_view(results):
    return {r.view: r for r in results}


def tracking_windows(frame, size_px: int, rng: np.random.Generator, jitter_px: float = 3.0):
    """The loop's tracking windows around centres ``jitter_px`` off the true ones."""
    centres = {name: (u + rng.uniform(-jitter_px, jitter_px), v + rng.uniform(-jitter_px,
                                                                              jitter_px))
               for name, (u, v) in frame.truth["centres_px"].items()}
    return window_views(centres, VIEWS, size_px)


def assert_accurate(errors: dict[str, list[float]], scale: float = 1.0, what: str = "") -> None:
    for view, e in errors.items():
        assert len(e) > 0, (what, view)
        assert np.mean(e) < scale * MEAN_PX[view], f"{what} {view}: mean {np.mean(e):.4f} px"
        assert np.max(e) < scale * MAX_PX[view], f"{what} {view}: max {np.max(e):.4f} px"


@pytest.fixture(params=[(p, b) for p in POLARITIES for b in (8, 16)],
                ids=lambda pb: f"{pb[0].value}-{pb[1]}bit")
def frames(request, sim):
    polarity, bits = request.param
    rig = sim(polarity, seed=21, camera={"bit_depth": bits})
    out = rig.random_frames(N_FRAMES, seed=21)
    assert out[0].image.dtype == (np.uint8 if bits == 8 else np.uint16)
    return polarity, out


@pytest.mark.parametrize("size_px", [48, 96])
def test_window_mode_is_accurate(frames, size_px):
    """Tracking windows 3 px off the droplet: 48 px holds the droplet alone, 96 px its satellite
    too (32 px above it), which is counted and not mistaken for the droplet."""
    polarity, shots = frames
    det = fast(polarity=polarity)
    rng = np.random.default_rng(size_px)
    errors = {"real": [], "mirror": []}
    for f in shots:
        windows = tracking_windows(f, size_px, rng)
        results = det.detect(f.image, windows, polarity)
        assert [r.view for r in results] == ["real", "mirror"]
        for res in results:
            assert res.ok, res
            if size_px == 96:
                assert res.satellites == 1, res
            errors[res.view].append(centre_error_px(res, f))
            assert abs(res.diameter_px - f.truth["diameter_px"][res.view]) < 1.5, res
    assert_accurate(errors, what=f"{polarity.value} {size_px} px windows")


def test_cold_mode_is_accurate_and_finds_the_droplet(frames):
    """The full views, nozzle in view and a satellite behind every droplet: the droplet is
    found (not the nozzle, not the satellite), as accurately as in a window, and the satellite
    is counted."""
    polarity, shots = frames
    det = fast(polarity=polarity)
    errors = {"real": [], "mirror": []}
    for f in shots:
        for res in det.detect(f.image, VIEWS, polarity):
            assert res.ok and res.satellites == 1, res
            errors[res.view].append(centre_error_px(res, f))
            grey = 255 if f.image.dtype == np.uint8 else 65535
            assert 0.3 * grey < res.contrast < 0.8 * grey, res  # grey levels of the input
    assert_accurate(errors, what=f"{polarity.value} cold")


@pytest.mark.parametrize("polarity", POLARITIES, ids=lambda p: p.value)
def test_window_mode_without_the_rigs_views_samples_the_ground_inside(sim, polarity):
    """Built without a RigContext the detector cannot know where a window's view ends, so it
    takes the ground from the window's own outer columns: noisier (most for a dark front-lit
    ground), still within a few hundredths of a pixel."""
    shots = sim(polarity, seed=22).random_frames(12, seed=22)
    det = fast(polarity=polarity, views=False)
    rng = np.random.default_rng(0)
    errors = {"real": [], "mirror": []}
    for f in shots:
        for res in det.detect(f.image, tracking_windows(f, 48, rng), polarity):
            assert res.ok, res
            errors[res.view].append(centre_error_px(res, f))
    assert_accurate(errors, scale=3.0, what=f"{polarity.value} without views")


def test_window_and_cold_mode_agree(sim):
    f = sim(Polarity.DARK, seed=23).shoot(40, -60, -90, 520)
    det = fast()
    cold = by_view(det.detect(f.image, VIEWS, Polarity.DARK))
    centres = {v: (r.u_px, r.v_px) for v, r in cold.items()}
    for size in (40, 64, 96, 128):
        for res in det.detect(f.image, window_views(centres, VIEWS, size), Polarity.DARK):
            ref = cold[res.view]
            assert res.ok, (size, res)
            assert np.hypot(res.u_px - ref.u_px, res.v_px - ref.v_px) < 0.02, (size, res, ref)


def test_results_are_full_frame_coordinates_for_windows_anywhere(sim):
    """Droplets near the views' corners and borders, windows of several sizes and placements
    around them (kept inside the view, as the tracker does): the same centre, in full-frame
    pixels."""
    rig = sim(Polarity.DARK, strobe=NO_SATELLITES, seed=24)
    det = fast()
    shots = [rig.shoot(x, y, z, delay) for x, y, z, delay in [
        (350, 0, -100, 500),  # real view, near its right border
        (-350, 330, -100, 500),  # real view near its left, mirror view near its left
        (0, -340, -20, 1080),  # low in both views, mirror near its right
        (0, 0, -300, 250),  # high in both views
    ]]
    rng = np.random.default_rng(1)
    checked = 0
    for f in shots:
        for size in (48, 72, 128):
            for _ in range(3):
                windows = tracking_windows(f, size, rng, jitter_px=6.0)
                for res, win in zip(det.detect(f.image, windows, Polarity.DARK), windows):
                    u, v = f.truth["centres_px"][res.view]
                    inside = (win.x_px + 20 <= u <= win.x_px + win.w_px - 21
                              and win.y_px + 20 <= v <= win.y_px + win.h_px - 21)
                    if not inside:  # the droplet's skirt may reach the window's border
                        continue
                    assert res.ok, (size, win, res)
                    assert centre_error_px(res, f) < 0.06, (size, win, res)
                    checked += 1
    assert checked > 40


@pytest.mark.parametrize("polarity", POLARITIES, ids=lambda p: p.value)
@pytest.mark.parametrize("side", ["left", "right", "top", "bottom"])
def test_window_cutting_the_droplet_is_edge(sim, polarity, side):
    """The droplet 10 px inside a 48 px window's border: cut by it, reported ``edge`` with its
    biased centroid (the loop then searches the full views)."""
    f = sim(polarity, seed=25).shoot(0, 0, -100, 500)
    dx, dy = {"left": (-14, 0), "right": (14, 0), "top": (0, -14), "bottom": (0, 14)}[side]
    centres = {n: (u - dx, v - dy) for n, (u, v) in f.truth["centres_px"].items()}
    for res in fast(polarity=polarity).detect(f.image, window_views(centres, VIEWS, 48),
                                              polarity):
        assert res.status is DetectStatus.EDGE, res
        assert "window's border" in res.message, res
        assert np.isfinite(res.u_px) and np.isfinite(res.v_px), res


@pytest.mark.parametrize("polarity", POLARITIES, ids=lambda p: p.value)
def test_empty_window_is_none(sim, polarity):
    rig = sim(polarity, seed=26)
    f = rig.shoot(0, 0, -100, 500)
    det = fast(polarity=polarity)
    # windows on plain ground, 120 px below the droplets
    centres = {n: (u, v + 120) for n, (u, v) in f.truth["centres_px"].items()}
    for size in (48, 96):
        for res in det.detect(f.image, window_views(centres, VIEWS, size), polarity):
            assert res.status is DetectStatus.NONE, res
            assert np.isnan(res.u_px) and np.isnan(res.v_px) and res.satellites == 0, res
    # no droplet at all: the windows where it would be, and the full views
    empty = sim(polarity, seed=26, strobe={"missing_probability": 1.0}).shoot(0, 0, -100, 500)
    for views in (window_views(f.truth["centres_px"], VIEWS, 48), VIEWS):
        for res in det.detect(empty.image, views, polarity):
            assert res.status is DetectStatus.NONE, res


@pytest.mark.parametrize("polarity", POLARITIES, ids=lambda p: p.value)
@pytest.mark.parametrize("z_um", [-150.0, -300.0])
def test_nozzle_alone_is_never_the_droplet(sim, polarity, z_um):
    f = sim(polarity, strobe={"missing_probability": 1.0}).shoot(30, -40, z_um, 500)
    assert all(v > 40 for _, v in f.truth["nozzle_tip_px"].values())  # the tip is in view
    for res in fast(polarity=polarity).detect(f.image, VIEWS, polarity):
        assert res.status is DetectStatus.NONE and res.satellites == 0, res


@pytest.mark.parametrize("delay_us", [60.0, 90.0])
def test_droplet_just_below_the_nozzle_is_found(sim, delay_us):
    """12 or 24 px below the tip: the cold mode tells it from the nozzle, and a tracking window
    into which the nozzle reaches still finds it."""
    f = sim(Polarity.DARK, strobe=NO_SATELLITES).shoot(0, 0, -200, delay_us)
    det = fast()
    for views in (VIEWS, window_views(f.truth["centres_px"], VIEWS, 96)):
        for res in det.detect(f.image, views, Polarity.DARK):
            assert res.ok and centre_error_px(res, f) < 0.05, res


def test_faint_droplet_below_a_dark_nozzle_is_found(sim):
    """The droplet blocks half the light, the nozzle 95 %: a cut at a fraction of the highest
    contrast (the nozzle's) misses the droplet, which the cold mode finds at the minimum
    contrast; its contrast is its own, not the nozzle's."""
    rig = sim(Polarity.DARK, strobe=NO_SATELLITES,
              camera={"nozzle_contrast": 0.95, "droplet_contrast": 0.5})
    f = rig.shoot(0, 0, -200, 60)
    for res in fast().detect(f.image, VIEWS, Polarity.DARK):
        assert res.ok and centre_error_px(res, f) < 0.05, res
        assert res.contrast < 110, res  # ~0.5 × 190 (real) or × 150 (mirror)


def test_droplet_merged_with_the_nozzle_is_not_ok(sim):
    f = sim(Polarity.DARK, strobe=NO_SATELLITES).shoot(0, 0, -200, 31)  # touching the tip
    det = fast()
    for views in (VIEWS, window_views(f.truth["centres_px"], VIEWS, 48)):
        for res in det.detect(f.image, views, Polarity.DARK):
            assert not res.ok, res


@pytest.mark.parametrize("count", [0, 1, 2])
def test_satellites_are_counted_in_cold_mode(sim, count):
    f = sim(Polarity.DARK, strobe={"satellite_count": count}).shoot(20, -30, -120, 550)
    assert f.truth["satellites"] == count
    for res in fast().detect(f.image, VIEWS, Polarity.DARK):
        assert res.ok and res.satellites == count, res
        assert centre_error_px(res, f) < 0.05, res


def test_a_much_smaller_second_blob_is_a_satellite_not_several(sim):
    """A 35 µm satellite (14 px, a third of the droplet's area) 48 px above it: in the
    defocused mirror view the two look closer in size than they are; their contrast mass
    still tells them apart."""
    rig = sim(Polarity.DARK, strobe={"satellite_diameter_um": 35.0, "satellite_gap_um": 120.0})
    f = rig.shoot(0, 0, -100, 500)
    for res in fast().detect(f.image, VIEWS, Polarity.DARK):
        assert res.ok and res.satellites == 1, res
        assert centre_error_px(res, f) < 0.05, res


def test_two_equal_droplets_are_several(sim):
    """48 px apart: several in the full views, and in a window that holds both."""
    rig = sim(Polarity.DARK, strobe={"satellite_diameter_um": 60.0, "satellite_gap_um": 120.0})
    f = rig.shoot(0, 0, -100, 500)
    det = fast()
    for res in det.detect(f.image, VIEWS, Polarity.DARK):
        assert res.status is DetectStatus.SEVERAL and np.isnan(res.u_px), res
    between = {n: (u, v - 24) for n, (u, v) in f.truth["centres_px"].items()}
    for res in det.detect(f.image, window_views(between, VIEWS, 112), Polarity.DARK):
        assert res.status is DetectStatus.SEVERAL and np.isnan(res.u_px), res


@pytest.mark.parametrize("where, stage_um, delay_us, view", [
    ("real right (the views' shared border)", (392, 0, -100), 500, "real"),
    ("real left", (-392, 0, -100), 500, "real"),
    ("mirror left", (0, 396, -100), 500, "mirror"),
    ("bottom", (0, 0, -20), 1120, "both"),
])
def test_droplet_cut_by_the_view_border_is_edge_in_cold_mode(sim, where, stage_um, delay_us,
                                                            view):
    f = sim(Polarity.DARK, strobe=NO_SATELLITES).shoot(*stage_um, delay_us)
    res = by_view(fast().detect(f.image, VIEWS, Polarity.DARK))
    for name in (["real", "mirror"] if view == "both" else [view]):
        assert res[name].status is DetectStatus.EDGE, (where, res[name])
        assert "view's border" in res[name].message, (where, res[name])
        assert np.isfinite(res[name].u_px)
    if view != "both":
        other = "mirror" if view == "real" else "real"
        assert res[other].ok and centre_error_px(res[other], f) < 0.05, res[other]


def test_faint_droplet_below_the_minimum_contrast_is_none(sim):
    faint = sim(Polarity.DARK, camera={"droplet_contrast": 0.02}).shoot(0, 0, -300, 500)
    det = fast()
    for views in (VIEWS, window_views(faint.truth["centres_px"], VIEWS, 48)):
        for res in det.detect(faint.image, views, Polarity.DARK):
            assert res.status is DetectStatus.NONE, res  # ~4 grey levels, noise ~2


def test_wrong_polarity_finds_nothing(sim):
    f = sim(Polarity.DARK).shoot(0, 0, -100, 500)
    for res in fast().detect(f.image, VIEWS, Polarity.BRIGHT):
        assert res.status is DetectStatus.NONE, res


def test_input_is_not_modified(sim):
    f = sim(Polarity.DARK).shoot(10, 10, -60, 450)
    image = np.array(f.image)  # writable: a write would go unnoticed but for the comparison
    det = fast()
    for views in (VIEWS, window_views(f.truth["centres_px"], VIEWS, 64)):
        assert all(r.ok for r in det.detect(image, views, Polarity.DARK))
        np.testing.assert_array_equal(image, f.image)
        assert not f.image.flags.writeable  # and a read-only frame works
        assert all(r.ok for r in det.detect(f.image, views, Polarity.DARK))


@pytest.mark.parametrize("image, status", [
    (np.zeros((480, 640), np.uint8), "none"),
    (np.full((480, 640), 255, np.uint8), "none"),
    (np.full((480, 640), 65535, np.uint16), "none"),
    (np.zeros((480, 640), np.uint16), "none"),
    (np.random.default_rng(0).integers(0, 256, (480, 640)).astype(np.uint8), None),
    (np.zeros((0, 0), np.uint8), "none"),
    (np.zeros((4, 4), np.uint8), "none"),
    (np.zeros((480,), np.uint8), "error"),
    (np.full((480, 640), np.nan, np.float32), "error"),
    (np.zeros((480, 640, 3), np.uint8), "error"),
], ids=["black", "white", "white16", "black16", "random", "empty", "tiny", "1d", "float", "rgb"])
@pytest.mark.parametrize("polarity", POLARITIES, ids=lambda p: p.value)
def test_odd_input_gives_a_status_not_an_exception(image, status, polarity):
    """Frames that are not 2-D uint8/uint16 are an ``error`` (a camera misconfigured), the
    others give statuses; random noise is never an ``ok`` droplet."""
    windows = (ViewRect("real", 100, 100, 48, 48), ViewRect("mirror", 600, 440, 96, 96))
    for views in (VIEWS, windows):
        res = fast(polarity=polarity).detect(image, views, polarity)
        assert [r.view for r in res] == ["real", "mirror"]
        for r in res:
            if status is None:
                assert not r.ok, r
            else:
                assert r.status.value == status, r
            if status == "error":
                assert "uint8 or uint16" in r.message, r


def test_views_partly_or_wholly_outside_the_image(sim):
    f = sim(Polarity.DARK, strobe=NO_SATELLITES).shoot(-200, 0, -100, 500)
    u, v = f.truth["centres_px"]["real"]
    views = [ViewRect("real", -50, 0, 300, 480), ViewRect("far", 1000, 0, 320, 480),
             ViewRect("sliver", 636, 0, 320, 480),
             ViewRect("real", int(u) - 24, int(v) - 24, 48, 48),
             ViewRect("window_off", 630, 470, 48, 48)]
    res = FastDetector().detect(f.image, views, Polarity.DARK)
    assert res[0].ok and centre_error_px(res[0], f) < 0.05, res[0]
    assert res[3].ok and centre_error_px(res[3], f) < 0.05, res[3]
    assert [r.status for r in (res[1], res[2], res[4])] == [DetectStatus.NONE] * 3, res


def test_shading_correction_setting_is_used(sim):
    """Front-lit droplets are shaded like the ground by the vignetting: without the correction
    their centroids lean toward the frame's centre (mean error ~0.03 px, against ~0.007)."""
    shots = sim(Polarity.BRIGHT, seed=27).random_frames(10, seed=27)
    on, off = fast(polarity=Polarity.BRIGHT), fast(FastDetectorSettings(shading_correction=False),
                                                   Polarity.BRIGHT)
    e_on, e_off = [], []
    for f in shots:
        for a, b in zip(on.detect(f.image, VIEWS, Polarity.BRIGHT),
                        off.detect(f.image, VIEWS, Polarity.BRIGHT)):
            assert a.ok and b.ok, (a, b)
            e_on.append(centre_error_px(a, f))
            e_off.append(centre_error_px(b, f))
    assert np.mean(e_off) > 2 * np.mean(e_on), (np.mean(e_off), np.mean(e_on))


@pytest.mark.parametrize("decimation", [1, 2, 8])
def test_other_decimations_find_the_droplet(sim, decimation):
    shots = sim(Polarity.DARK, seed=28).random_frames(4, seed=28)
    det = fast(FastDetectorSettings(decimation=decimation))
    for f in shots:
        for res in det.detect(f.image, VIEWS, Polarity.DARK):
            assert res.ok and centre_error_px(res, f) < 0.05, res


def test_window_max_px_decides_the_mode(sim):
    """A 200 px window is searched cold with the default ``window_max_px`` (128), in window
    mode with 256: both find the droplet."""
    f = sim(Polarity.DARK, seed=29).shoot(0, 0, -100, 500)
    windows = window_views(f.truth["centres_px"], VIEWS, 200)
    for wmax in (128, 256):
        for res in fast(FastDetectorSettings(window_max_px=wmax)).detect(f.image, windows,
                                                                         Polarity.DARK):
            assert res.ok and centre_error_px(res, f) < 0.05, (wmax, res)


def test_registered_with_documented_settings(registry):
    reg = registry.get("detector", "fast")
    assert reg is not None and reg.settings is FastDetectorSettings
    for name, field in FastDetectorSettings.model_fields.items():
        assert field.description, name
    det = reg.factory(reg.settings(weight_fraction=0.2), context())
    assert det.settings.weight_fraction == 0.2
    with pytest.raises(ValueError):
        reg.settings(unknown_key=1)
    with pytest.raises(ValueError):
        reg.settings(decimation=3)
