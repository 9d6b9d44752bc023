"""The paper detector on frames of the simulated rig: accuracy, statuses, odd input, settings."""

from __future__ import annotations

import numpy as np
import pytest

from dropwatch.types import DetectStatus, Polarity, ViewRect
from dropwatch_plugins.detectors.paper import PaperDetector, PaperDetectorSettings

from .conftest import VIEWS, centre_error_px

POLARITIES = [Polarity.DARK, Polarity.BRIGHT]
NO_SATELLITES = {"satellite_probability": 0.0}


def by_view(results):
    return {r.view: r for r in results}


@pytest.mark.parametrize("polarity", POLARITIES, ids=lambda p: p.value)
def test_centroid_within_a_tenth_of_a_pixel(sim, polarity):
    """Nozzle in view and a trailing satellite; mirror view defocused (σ ≈ 2.7 px) and 80 %
    as bright; vignetting; shot and read noise; 2 µs flash smear."""
    frames = sim(polarity, seed=7).random_frames(20, seed=7)
    det = PaperDetector()
    err = {"real": [], "mirror": []}
    for f in frames:
        for res in det.detect(f.image, VIEWS, polarity):
            assert res.ok, res
            assert res.satellites == 1, res
            err[res.view].append(centre_error_px(res, f))
    for view, e in err.items():
        assert max(e) < 0.1, f"{polarity.value} {view}: max error {max(e):.3f} px"
        assert np.mean(e) < 0.05, f"{polarity.value} {view}: mean error {np.mean(e):.3f} px"


@pytest.mark.parametrize("polarity", POLARITIES, ids=lambda p: p.value)
def test_uint16_frames_are_as_accurate(sim, polarity):
    frames = sim(polarity, seed=3, camera={"bit_depth": 16}).random_frames(6, seed=3)
    for f in frames:
        assert f.image.dtype == np.uint16
        for res in PaperDetector().detect(f.image, VIEWS, polarity):
            assert res.ok and res.satellites == 1, res
            assert centre_error_px(res, f) < 0.1, res
            assert res.contrast > 255 * 50  # in the input's own grey levels


@pytest.mark.parametrize("polarity", POLARITIES, ids=lambda p: p.value)
def test_strong_vignetting_does_not_tilt_the_droplet(sim, polarity):
    """60 % fall-off at the corners: the contrast is taken relative to the local background."""
    frames = sim(polarity, seed=5, camera={"vignetting": 0.6}).random_frames(8, seed=5)
    for f in frames:
        for res in PaperDetector().detect(f.image, VIEWS, polarity):
            assert res.ok and centre_error_px(res, f) < 0.1, res


def test_local_hot_spot_in_the_backlight_is_levelled_by_the_ring(sim):
    """A 10 % brighter spot of the diffuser (σ 20 px) beside each droplet, which the smooth
    background cannot follow: the plane fitted to the ring of ground around the droplet can."""
    frames = sim(Polarity.DARK, seed=9).random_frames(8, seed=9)
    yy, xx = np.mgrid[:480, :640].astype(np.float32)
    for f in frames:
        img = f.image.astype(np.float32)
        for u, v in f.truth["centres_px"].values():
            img *= 1 + 0.1 * np.exp(-((xx - u - 30) ** 2 + (yy - v) ** 2) / (2 * 20.0**2))
        img = np.clip(np.rint(img), 0, 255).astype(np.uint8)
        for res in PaperDetector().detect(img, VIEWS, Polarity.DARK):
            assert res.ok and centre_error_px(res, f) < 0.1, res


def test_size_shape_and_contrast_are_reported(sim):
    f = sim(Polarity.DARK).shoot(0, 0, -80, 500)
    for res in PaperDetector().detect(f.image, VIEWS, Polarity.DARK):
        true_d = f.truth["diameter_px"][res.view]  # 24 px; the 50 % cut of a blurred disk ≈ it
        assert abs(res.diameter_px - true_d) < 1.5, res
        assert res.circularity > 0.95, res
        # droplet blocks 85 % of ~190 (real) or ~150 (mirror, 80 %) grey levels, less the blur
        assert {"real": 140 < res.contrast < 175, "mirror": 95 < res.contrast < 145}[res.view], res


@pytest.mark.parametrize("count", [0, 1, 2])
def test_satellites_are_counted(sim, count):
    rig = sim(Polarity.DARK, strobe={"satellite_count": count})
    f = rig.shoot(20, -30, -120, 550)
    assert f.truth["satellites"] == count
    for res in PaperDetector().detect(f.image, VIEWS, Polarity.DARK):
        assert res.ok and res.satellites == count, res
        assert centre_error_px(res, f) < 0.1, res


def test_empty_views_are_none(sim):
    # no droplet, and the nozzle well above the views
    f = sim(Polarity.DARK, strobe={"missing_probability": 1.0}).shoot(0, 0, 300, 500)
    for res in PaperDetector().detect(f.image, VIEWS, Polarity.DARK):
        assert res.status is DetectStatus.NONE, res
        assert np.isnan(res.u_px) and np.isnan(res.v_px) and res.satellites == 0


@pytest.mark.parametrize("polarity", POLARITIES, ids=lambda p: p.value)
@pytest.mark.parametrize("z_um", [-150.0, -300.0])
def test_nozzle_alone_is_never_the_droplet(sim, polarity, z_um):
    f = sim(polarity, strobe={"missing_probability": 1.0}).shoot(30, -40, z_um, 500)
    assert all(v > 40 for _, v in f.truth["nozzle_tip_px"].values())  # the tip is in view
    for res in PaperDetector().detect(f.image, VIEWS, polarity):
        assert res.status is DetectStatus.NONE, res
        assert res.satellites == 0, res


@pytest.mark.parametrize("delay_us", [60.0, 90.0])
def test_droplet_just_below_the_nozzle_is_found_not_pulled(sim, delay_us):
    """The droplet's top 12 px (60 µs) or 24 px (90 µs) below the tip: in the defocused mirror
    view their skirts touch at the candidate threshold."""
    f = sim(Polarity.DARK, strobe=NO_SATELLITES).shoot(0, 0, -200, delay_us)
    for res in PaperDetector().detect(f.image, VIEWS, Polarity.DARK):
        assert res.ok, res
        assert centre_error_px(res, f) < 0.1, res


def test_droplet_in_the_skirt_of_the_nozzle_is_several(sim):
    """4 px below the tip: sharp in the direct view (ok), but in the defocused mirror view the
    nozzle's skirt would pull the centroid by ~0.2 px, so that view says so instead."""
    f = sim(Polarity.DARK, strobe=NO_SATELLITES).shoot(0, 0, -200, 40)
    real, mirror = PaperDetector().detect(f.image, VIEWS, Polarity.DARK)
    assert real.ok and centre_error_px(real, f) < 0.1, real
    assert mirror.status is DetectStatus.SEVERAL and "skirt" in mirror.message, mirror
    lax = PaperDetector(PaperDetectorSettings(max_neighbour_bias_px=5.0))
    biased = lax.detect(f.image, VIEWS, Polarity.DARK)[1]
    assert biased.ok and centre_error_px(biased, f) > 0.1, biased  # what the check prevents


@pytest.mark.parametrize("polarity", POLARITIES, ids=lambda p: p.value)
def test_droplet_overlapping_the_nozzle_is_not_ok(sim, polarity):
    """A large faint droplet still over the tip: in bright light droplet and nozzle add up, so
    its cut looks round but is pulled toward the nozzle; it must not be reported ok."""
    rig = sim(polarity, strobe={**NO_SATELLITES, "droplet_diameter_um": 105.0},
              camera={"droplet_contrast": 0.2})
    for delay_us in (0.0, 20.0, 40.0):
        f = rig.shoot(0, 0, -150, delay_us)
        for res in PaperDetector().detect(f.image, VIEWS, polarity):
            assert not res.ok, (delay_us, res)


def test_droplet_merged_with_the_nozzle_is_not_ok(sim):
    f = sim(Polarity.DARK, strobe=NO_SATELLITES).shoot(0, 0, -200, 31)  # touching the tip
    for res in PaperDetector().detect(f.image, VIEWS, Polarity.DARK):
        assert not res.ok, res


def test_faint_droplet_near_a_dark_nozzle_is_cut_at_its_own_peak(sim):
    """The droplet blocks half the light, the nozzle 95 %: cut at half the nozzle's contrast the
    droplet is a small core; it is measured at half its own peak. When even that joins the
    nozzle (defocused mirror view, 3 px gap) the view is not ok and says so."""
    rig = sim(Polarity.DARK, strobe=NO_SATELLITES,
              camera={"nozzle_contrast": 0.95, "droplet_contrast": 0.5})
    f = rig.shoot(0, 0, -200, 60)
    for res in PaperDetector().detect(f.image, VIEWS, Polarity.DARK):
        assert res.ok and centre_error_px(res, f) < 0.1, res
    f = rig.shoot(0, 0, -200, 38)
    real, mirror = PaperDetector().detect(f.image, VIEWS, Polarity.DARK)
    assert real.ok and centre_error_px(real, f) < 0.1, real
    assert mirror.status is DetectStatus.NONE and "merged" in mirror.message, mirror


def test_two_equal_droplets_are_several(sim):
    rig = sim(Polarity.DARK, strobe={"satellite_diameter_um": 60.0, "satellite_gap_um": 120.0})
    f = rig.shoot(0, 0, -100, 500)
    for res in PaperDetector().detect(f.image, VIEWS, Polarity.DARK):
        assert res.status is DetectStatus.SEVERAL, res
        assert np.isnan(res.u_px)


def test_a_much_smaller_second_blob_is_a_satellite_not_several(sim):
    rig = sim(Polarity.DARK, strobe={"satellite_diameter_um": 35.0, "satellite_gap_um": 120.0})
    f = rig.shoot(0, 0, -100, 500)
    for res in PaperDetector().detect(f.image, VIEWS, Polarity.DARK):
        assert res.ok and res.satellites == 1, res
        assert centre_error_px(res, f) < 0.1, res


@pytest.mark.parametrize("where, stage_um, delay_us, view", [
    ("real right (the views' shared border)", (392, 0, -100), 500, "real"),
    ("real right, half cut off", (400, 0, -100), 500, "real"),
    ("real left", (-392, 0, -100), 500, "real"),
    ("mirror left", (0, 396, -100), 500, "mirror"),
    ("bottom", (0, 0, -20), 1120, "both"),
])
def test_droplet_cut_by_the_border_is_edge(sim, where, stage_um, delay_us, view):
    f = sim(Polarity.DARK, strobe=NO_SATELLITES).shoot(*stage_um, delay_us)
    res = by_view(PaperDetector().detect(f.image, VIEWS, Polarity.DARK))
    for name in (["real", "mirror"] if view == "both" else [view]):
        assert res[name].status is DetectStatus.EDGE, (where, res[name])
        assert np.isfinite(res[name].u_px)  # the biased centroid is still given, for diagnosis
    if view != "both":
        other = "mirror" if view == "real" else "real"
        assert res[other].ok, res[other]


def test_droplet_near_but_inside_the_border_is_ok(sim):
    f = sim(Polarity.DARK, strobe=NO_SATELLITES).shoot(350, 0, -100, 500)
    res = by_view(PaperDetector().detect(f.image, VIEWS, Polarity.DARK))["real"]
    assert f.truth["centres_px"]["real"][0] > 295
    assert res.ok and centre_error_px(res, f) < 0.1, res


def test_input_is_not_modified(sim):
    f = sim(Polarity.DARK).shoot(10, 10, -60, 450)
    image = np.array(f.image)  # a writable copy: a write would go unnoticed but for the check
    assert image.flags.writeable
    res = PaperDetector().detect(image, VIEWS, Polarity.DARK)
    assert all(r.ok for r in res), res
    np.testing.assert_array_equal(image, f.image)
    # and a read-only frame works (any write would raise and show as status ERROR)
    assert not f.image.flags.writeable
    assert all(r.ok for r in PaperDetector().detect(f.image, VIEWS, Polarity.DARK))


@pytest.mark.parametrize("image", [
    np.zeros((480, 640), np.uint8),
    np.full((480, 640), 255, np.uint8),
    np.full((480, 640), 65535, np.uint16),
    np.zeros((480, 640), np.uint16),
    np.random.default_rng(0).integers(0, 256, (480, 640)).astype(np.uint8),
    np.zeros((0, 0), np.uint8),
    np.zeros((4, 4), np.uint8),
    np.zeros((480,), np.uint8),
    np.full((480, 640), np.nan, np.float32),
], ids=["black", "white", "white16", "black16", "random", "empty", "tiny", "1d", "nan"])
@pytest.mark.parametrize("polarity", POLARITIES, ids=lambda p: p.value)
def test_odd_input_gives_a_status_not_an_exception(image, polarity):
    res = PaperDetector().detect(image, VIEWS, polarity)
    assert [r.view for r in res] == ["real", "mirror"]
    assert all(r.status is DetectStatus.NONE for r in res), res


def test_views_partly_or_wholly_outside_the_image(sim):
    f = sim(Polarity.DARK, strobe=NO_SATELLITES).shoot(-200, 0, -100, 500)
    views = [ViewRect("real", -50, 0, 300, 480), ViewRect("far", 1000, 0, 320, 480),
             ViewRect("sliver", 636, 0, 320, 480)]
    res = PaperDetector().detect(f.image, views, Polarity.DARK)
    assert res[0].ok and centre_error_px(res[0], f) < 0.1, res[0]
    assert [r.status for r in res[1:]] == [DetectStatus.NONE, DetectStatus.NONE], res


def test_wrong_polarity_finds_nothing(sim):
    f = sim(Polarity.DARK).shoot(0, 0, -100, 500)
    for res in PaperDetector().detect(f.image, VIEWS, Polarity.BRIGHT):
        assert res.status is DetectStatus.NONE, res


def test_faint_droplet_below_the_minimum_contrast_is_none(sim):
    faint = sim(Polarity.DARK, camera={"droplet_contrast": 0.02}).shoot(0, 0, -300, 500)
    for res in PaperDetector().detect(faint.image, VIEWS, Polarity.DARK):
        assert res.status is DetectStatus.NONE, res  # ~4 grey levels, noise ~1.5
    clear = sim(Polarity.DARK, camera={"droplet_contrast": 0.15}).shoot(0, 0, -300, 500)
    for res in PaperDetector().detect(clear.image, VIEWS, Polarity.DARK):
        assert res.ok, res


@pytest.mark.parametrize("mode", ["weighted", "binary"])
def test_other_centroid_settings_are_used_and_coarser(sim, mode):
    frames = sim(Polarity.BRIGHT, seed=4, camera={"ambient_light": 0.1, "vignetting": 0.5}
                 ).random_frames(8, seed=4)
    area = PaperDetector(PaperDetectorSettings(centroid="area"))
    other = PaperDetector(PaperDetectorSettings(centroid=mode))
    ea, eo = [], []
    for f in frames:
        for a, o in zip(area.detect(f.image, VIEWS, Polarity.BRIGHT),
                        other.detect(f.image, VIEWS, Polarity.BRIGHT)):
            assert a.ok and o.ok
            ea.append(centre_error_px(a, f))
            eo.append(centre_error_px(o, f))
    assert max(eo) < 0.3 and np.mean(eo) > np.mean(ea)


def test_registered_with_documented_settings(registry):
    reg = registry.get("detector", "paper")
    assert reg is not None and reg.settings is PaperDetectorSettings
    for name, field in PaperDetectorSettings.model_fields.items():
        assert field.description, name
    s = reg.settings()
    assert s.threshold_fraction == 0.5 and s.centroid == "area"
    det = reg.factory(reg.settings(sigma_px=2.0), None)
    assert det.settings.sigma_px == 2.0
    with pytest.raises(ValueError):
        reg.settings(unknown_key=1)


def test_round_blob_hanging_from_the_top_is_the_nozzle():
    from .test_hough import hanging_drop_frame

    real = PaperDetector().detect(hanging_drop_frame(), VIEWS, Polarity.DARK)[0]
    assert real.status is DetectStatus.NONE and real.satellites == 0, real


def shadowgraph(shapes, h=240, w=320):
    """A backlit frame (grey 200) with dark shapes, blurred as a lens would."""
    import cv2

    img = np.full((h, w), 200, np.uint8)
    for kind, a, b in shapes:
        if kind == "disk":
            cv2.circle(img, a, b, 40, -1)
        else:
            cv2.rectangle(img, a, b, 40, -1)
    return cv2.GaussianBlur(img, (0, 0), 1.5)


# A droplet with a ligament running out of the view's right edge: its region is far longer than
# the circle of its area. And a chain in one blob: a droplet, a second one as large touching it,
# a satellite touching that one. Both raised (IndexError, ValueError) inside the paper family;
# now the droplet is cut off its ligament and measured, and the chain is two droplets.
TAIL = [("disk", (150, 120), 12), ("bar", (150, 117), (319, 123))]
CHAIN = [("disk", (100, 120), 15), ("disk", (134, 120), 14), ("disk", (159, 120), 5)]


@pytest.mark.parametrize("name", ["paper", "weighted", "fit"])
def test_a_tail_or_a_chain_of_blobs_is_a_status_not_an_exception(registry, name):
    reg = registry.get("detector", name)
    detector = reg.factory(reg.settings(), None)
    view = (ViewRect("real", 0, 0, 320, 240),)
    (tail,) = detector.detect(shadowgraph(TAIL), view, Polarity.DARK)
    assert tail.ok, tail.message
    # a ligament half as wide as the droplet's radius pulls the paper's area centroid by ~0.3 px
    assert abs(tail.u_px - 150) < 0.4 and abs(tail.v_px - 120) < 0.05, tail
    (chain,) = detector.detect(shadowgraph(CHAIN), view, Polarity.DARK)
    assert chain.status is DetectStatus.SEVERAL and "droplet-sized" in chain.message, chain.message
