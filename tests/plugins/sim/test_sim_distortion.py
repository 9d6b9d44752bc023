"""Radial lens distortion of the simulated camera (``camera.distortion_corner_px``): the pure
model, where the droplet and the nozzle land in the frames, and the detector following them."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dropwatch.config import parse_config
from dropwatch.geometry import refinement
from dropwatch.types import Polarity
from dropwatch_plugins.sim import crlb
from dropwatch_plugins.sim.optics import (VIEWS, RadialDistortion, k1_for_corner_shift,
                                          radial_distort_px, radial_distortion_jacobian)

from helpers import sim_rig_config

from cli_helpers import config_error

EXACT_STAGE = {"backlash_um": (0.0, 0.0, 0.0), "position_error_um": 0.0}
CENTRE_PX = (319.5, 239.5)  # frame centre of the default 640×480 sensor (pixel centres at ints)
CORNERS_PX = np.array([[0.0, 0.0], [639.0, 0.0], [0.0, 479.0], [639.0, 479.0]])
# A stage position that puts the droplet (550 µs below the nozzle) near the lower-left corner of
# the direct view, ~330 px from the frame centre, where the distortion is large.
NEAR_CORNER_STAGE_UM = (-300.0, 0.0, -400.0)


def _hand_k1(corner_px: float) -> float:
    """k1 at the 1000 px scale written out for 640×480: shift = r·k1·(r/1000)²."""
    r = math.hypot(319.5, 239.5)
    return corner_px * 1000.0**2 / r**3


def _radius(uv) -> np.ndarray:
    return np.linalg.norm(np.asarray(uv) - CENTRE_PX, axis=-1)


# --- the pure model ------------------------------------------------------------------------------

@pytest.mark.parametrize("corner_px", [1.0, -1.0, 2.5])
def test_a_point_at_the_frame_corner_moves_radially_by_the_set_shift(corner_px):
    lens = RadialDistortion.from_corner_shift(corner_px, 640, 480)
    assert lens.centre_px == CENTRE_PX
    assert lens.k[0] == pytest.approx(_hand_k1(corner_px), rel=1e-12)
    moved = lens.apply(CORNERS_PX)
    np.testing.assert_allclose(_radius(moved) - _radius(CORNERS_PX), corner_px, atol=1e-6)
    # Radially: the shift is parallel to the ray from the centre.
    d0, d1 = CORNERS_PX - CENTRE_PX, moved - CENTRE_PX
    np.testing.assert_allclose(d0[:, 0] * d1[:, 1] - d0[:, 1] * d1[:, 0], 0.0, atol=1e-9)


def test_the_centre_does_not_move_and_the_shift_grows_as_the_cube_of_the_radius():
    lens = RadialDistortion.from_corner_shift(1.0, 640, 480)
    np.testing.assert_array_equal(lens.apply(np.array(CENTRE_PX)), CENTRE_PX)
    half_way = np.array(CENTRE_PX) + 0.5 * (CORNERS_PX[3] - CENTRE_PX)
    assert _radius(lens.apply(half_way)) - _radius(half_way) == pytest.approx(1.0 / 8, abs=1e-6)


def test_zero_distortion_returns_the_pixels_unchanged_to_the_bit():
    uv = np.random.default_rng(0).uniform(0, 640, (50, 2))
    np.testing.assert_array_equal(RadialDistortion(CENTRE_PX).apply(uv), uv)
    np.testing.assert_array_equal(RadialDistortion(CENTRE_PX).jacobian(uv[0]), np.eye(2))


def test_the_sim_lens_is_the_core_model_so_a_calibration_can_remove_it():
    k1 = k1_for_corner_shift(1.0, math.hypot(319.5, 239.5))
    uv = np.random.default_rng(1).uniform([0, 0], [640, 480], (200, 2))
    observed = radial_distort_px(uv, (k1, 0.0), CENTRE_PX)
    np.testing.assert_allclose(observed, refinement.distort_px(uv, [k1], CENTRE_PX), atol=1e-9)
    np.testing.assert_allclose(refinement.undistort_px(observed, [k1], CENTRE_PX), uv, atol=1e-9)


def test_jacobian_matches_finite_differences():
    k = (0.03, -0.01)
    uv, h = np.array([40.0, 410.0]), 1e-4
    numeric = np.stack([(radial_distort_px(uv + e, k, CENTRE_PX)
                         - radial_distort_px(uv - e, k, CENTRE_PX)) / (2 * h)
                        for e in (np.array([h, 0.0]), np.array([0.0, h]))], axis=1)
    np.testing.assert_allclose(radial_distortion_jacobian(uv, k, CENTRE_PX), numeric, atol=1e-8)


# --- the simulated camera ------------------------------------------------------------------------

def _ideal_px(camera, view, point_um) -> np.ndarray:
    """The pinhole projection, bypassing the rig's lens."""
    return camera.rig.camera(view).project(np.asarray(point_um, dtype=float))


def _distorted_by_hand(camera, view, point_um, corner_px) -> np.ndarray:
    """distort(project(X)) computed here from the formula, not through the rig."""
    d = _ideal_px(camera, view, point_um) - CENTRE_PX
    return CENTRE_PX + d * (1.0 + _hand_k1(corner_px) * (d @ d) / 1000.0**2)


def test_without_distortion_the_centres_are_the_pinhole_projection(make_rig, shoot):
    stage, strobe, camera, _ = make_rig(stage=EXACT_STAGE)
    assert camera.settings.distortion_corner_px == 0.0 and camera.rig.distortion is None
    stage.move_to(*NEAR_CORNER_STAGE_UM)
    f = shoot(strobe, camera)
    for view in VIEWS:
        assert f.truth["centres_px"][view] == tuple(_ideal_px(camera, view,
                                                              f.truth["droplet_um"]))
        assert f.truth["nozzle_tip_px"][view] == tuple(_ideal_px(camera, view,
                                                                 f.truth["stage_um"]))


def test_an_explicit_zero_renders_the_same_frames_as_the_default(make_rig, shoot):
    frames = []
    for camera_settings in ({}, {"distortion_corner_px": 0.0}):
        stage, strobe, camera, _ = make_rig(stage=EXACT_STAGE, camera=camera_settings)
        stage.move_to(*NEAR_CORNER_STAGE_UM)
        frames.append(shoot(strobe, camera))
    np.testing.assert_array_equal(frames[0].image, frames[1].image)
    assert frames[0].truth == frames[1].truth


@pytest.mark.parametrize("corner_px", [1.0, -1.0])
def test_truth_centres_and_nozzle_tip_are_distort_of_project_in_both_views(make_rig, shoot,
                                                                           corner_px):
    stage, strobe, camera, _ = make_rig(stage=EXACT_STAGE,
                                        camera={"distortion_corner_px": corner_px})
    for position in ((0.0, 0.0, 0.0), NEAR_CORNER_STAGE_UM):
        stage.move_to(*position)
        f = shoot(strobe, camera)
        X = f.truth["droplet_um"]
        assert camera.centres_px(X) == f.truth["centres_px"]
        for view in VIEWS:
            np.testing.assert_allclose(f.truth["centres_px"][view],
                                       _distorted_by_hand(camera, view, X, corner_px), atol=1e-9)
            np.testing.assert_allclose(f.truth["nozzle_tip_px"][view],
                                       _distorted_by_hand(camera, view, f.truth["stage_um"],
                                                          corner_px), atol=1e-9)
    # Near the corner the droplet really moved: outward for pincushion, inward for barrel.
    ideal = _ideal_px(camera, "real", X)
    shift = _radius(f.truth["centres_px"]["real"]) - _radius(ideal)
    assert abs(shift) > 0.3 and np.sign(shift) == np.sign(corner_px)


def test_the_scene_the_crlb_renders_has_the_distorted_droplet(make_rig):
    stage, _, camera, _ = make_rig(stage=EXACT_STAGE, camera={"distortion_corner_px": 2.0})
    point = (-300.0, 0.0, -950.0)
    centres = camera.centres_px(point)
    for content in camera.droplet_scene(point):
        disk = content.disks[0]
        assert (disk.u_px, disk.v_px) == centres[content.view]
    # The geometric cross-check of the bound differentiates the observed position: the pinhole
    # Jacobian times the lens's.
    rig = camera.rig
    for view in VIEWS:
        ideal = _ideal_px(camera, view, point)
        pinhole = np.stack([(_ideal_px(camera, view, np.add(point, e))
                             - _ideal_px(camera, view, np.subtract(point, e))) / 2.0
                            for e in np.eye(3)], axis=1)
        expected = radial_distortion_jacobian(ideal, rig.distortion.k, CENTRE_PX) @ pinhole
        np.testing.assert_allclose(crlb.projection_jacobian(rig, view, point), expected,
                                   rtol=1e-5)


def test_the_paper_detector_follows_the_distorted_centre(make_rig, shoot, registry):
    reg = registry.get("detector", "paper")
    detector = reg.factory(reg.settings(), None)
    stage, strobe, camera, context = make_rig(stage=EXACT_STAGE,
                                              camera={"distortion_corner_px": 2.0})
    stage.move_to(*NEAR_CORNER_STAGE_UM)
    to_observed, to_ideal = [], []
    for _ in range(4):
        f = shoot(strobe, camera)
        results = {r.view: r for r in detector.detect(f.image, context.views, Polarity.DARK)}
        found = {v: np.array([results[v].u_px, results[v].v_px]) for v in VIEWS}
        to_observed.append([found[v] - f.truth["centres_px"][v] for v in VIEWS])
        to_ideal.append([found[v] - _ideal_px(camera, v, f.truth["droplet_um"]) for v in VIEWS])
    # Mean over the frames: the blurred mirror view scatters by ~0.01 px a frame.
    err_observed = np.linalg.norm(np.mean(to_observed, axis=0), axis=-1)
    err_ideal = np.linalg.norm(np.mean(to_ideal, axis=0), axis=-1)
    assert np.all(err_observed < 0.05), err_observed
    assert np.all(err_ideal > 0.3), err_ideal  # the lens moved it well beyond that


# --- the setting ---------------------------------------------------------------------------------



def _config_error(registry, value) -> str:
    data = sim_rig_config()
    data["camera"]["distortion_corner_px"] = value
    return config_error(registry, data)


def test_the_setting_is_read_from_the_config(registry):
    data = sim_rig_config()
    data["camera"]["distortion_corner_px"] = -1.5
    config = parse_config(data, registry, "rig.yaml")
    assert config.plugins["camera"].settings.distortion_corner_px == -1.5


@pytest.mark.parametrize("value, why", [("lots", "valid number"), (float("nan"), "finite"),
                                        (-150.0, "folds the image over at the corners")])
def test_a_bad_value_is_a_one_line_config_error(registry, value, why):
    msg = _config_error(registry, value)
    assert msg.startswith("rig.yaml: camera.distortion_corner_px: ") and why in msg, msg
