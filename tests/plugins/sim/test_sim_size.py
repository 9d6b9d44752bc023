"""The simulated droplet's size: what is drawn has the truth's projected area (lens distortion
and perspective included), the configured volume, and the drive changes the volume."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from dropwatch_plugins.sim.optics import VIEWS
from dropwatch_plugins.sim.render import ViewContent

EXACT_STAGE = {"backlash_um": (0.0, 0.0, 0.0), "position_error_um": 0.0}
# Near the lower-left corner of the direct view (~38, 399 px), ~330 px from the frame centre,
# where 2 px of corner distortion grows an image's area by ~1.3 % (0.6 % in the mirror view).
NEAR_CORNER_UM = (-300.0, 0.0, -950.0)


def _outline_area_px(rig, view, point_um, half_width_um, half_height_um, n=300) -> float:
    """Area (px²) of the observed image of the spheroid, independently of the renderer: the
    convex hull of its surface points projected through the rig's full pinhole and lens."""
    theta, phi = np.meshgrid(np.linspace(0.0, np.pi, n), np.linspace(0.0, 2.0 * np.pi, 2 * n))
    surface = np.stack([half_width_um * np.sin(theta) * np.cos(phi),
                        half_width_um * np.sin(theta) * np.sin(phi),
                        half_height_um * np.cos(theta)], axis=-1).reshape(-1, 3)
    return float(ConvexHull(rig.image_px(view, surface + np.asarray(point_um))).volume)


def _darkened_area_px(camera, contents, rect) -> float:
    """Σ (background − pixel) / (background · contrast) over the view, noiseless: the area the
    drawn droplet covers (the capillary left out)."""
    renderer = camera.renderer
    background = renderer.render_electrons([])
    droplet_only = [ViewContent(c.view, c.disks) for c in contents]
    image = renderer.render_electrons(droplet_only)
    rows, cols = rect.slices()
    shadow = (background - image)[rows, cols] / (background[rows, cols]
                                                  * renderer.look.droplet_contrast)
    return float(shadow.sum())


@pytest.mark.parametrize("aspect", [1.0, 1.3])
def test_the_drawn_droplet_covers_the_truths_area_at_a_corner_with_distortion(make_rig,
                                                                              aspect):
    _, _, camera, context = make_rig(stage=EXACT_STAGE, camera={"distortion_corner_px": 2.0})
    rects = {v.name: v for v in context.views}
    truth = camera.droplet_truth(NEAR_CORNER_UM, aspect=aspect)
    contents = camera.droplet_scene(NEAR_CORNER_UM, aspect=aspect)
    a_um, c_um = truth["semi_axes_um"]
    assert a_um**2 * c_um == pytest.approx(30.0**3, rel=1e-12)  # the volume is kept
    assert c_um / a_um == pytest.approx(aspect, rel=1e-12)
    for view in VIEWS:
        exact = _outline_area_px(camera.rig, view, NEAR_CORNER_UM, a_um, c_um)
        assert truth["droplet_area_px"][view] == pytest.approx(exact, rel=1e-4), view
        drawn = _darkened_area_px(camera, contents, rects[view])
        assert drawn == pytest.approx(truth["droplet_area_px"][view], rel=2e-3), view
        # The check can fail: a disk of the local scale alone (what was drawn before) is off
        # by far more than its tolerance here.
        round_px = math.pi * (truth["diameter_px"][view] / 2.0) ** 2 * aspect ** (1.0 / 3.0)
        assert abs(exact / round_px - 1.0) > 0.005, view


def test_default_frames_carry_the_size_truth_of_a_60_um_sphere(make_rig, shoot):
    _, strobe, camera, _ = make_rig(stage=EXACT_STAGE)
    truth = shoot(strobe, camera).truth
    assert truth["diameter_um"] == 60.0
    assert truth["volume_pl"] == pytest.approx(math.pi / 6.0 * 60.0**3 / 1000.0, rel=1e-12)
    assert truth["aspect"] == 1.0 and truth["semi_axes_um"] == (30.0, 30.0)
    assert truth["satellite_volumes_pl"] == [] and truth["satellites_um"] == []
    assert truth["attached"] is False and truth["ligament_length_um"] == 0.0
    assert truth["break_off_us"] is None


def test_the_volume_setting_sets_the_droplet_and_its_drawn_size(make_rig, shoot):
    areas = {}
    for volume_pl in (20.0, 80.0):
        _, strobe, camera, _ = make_rig(stage=EXACT_STAGE,
                                        strobe={"droplet_volume_pl": volume_pl})
        truth = shoot(strobe, camera).truth
        assert truth["volume_pl"] == pytest.approx(volume_pl, rel=1e-12)
        assert truth["diameter_um"] == pytest.approx((6.0 * volume_pl * 1000.0 / math.pi)
                                                     ** (1.0 / 3.0), rel=1e-12)
        areas[volume_pl] = truth["droplet_area_px"]
    for view in VIEWS:  # area ∝ volume^(2/3)
        assert areas[80.0][view] / areas[20.0][view] == pytest.approx(4.0 ** (2.0 / 3.0),
                                                                      rel=1e-9)


def test_the_drive_voltage_changes_the_volume_as_well_as_the_speed(make_rig, shoot):
    _, strobe, camera, _ = make_rig(stage=EXACT_STAGE, strobe={
        "droplet_volume_pl": 50.0, "volume_per_volt_pl": 2.5, "drive_step_V": -1.0,
        "drive_step_at_droplet": 3})
    at_ref = shoot(strobe, camera).truth
    strobe.set_drive_voltage_V(44.0)  # 2 V above the reference
    raised = shoot(strobe, camera).truth
    stepped = shoot(strobe, camera).truth  # droplet 3: the uncommanded −1 V step
    assert at_ref["volume_pl"] == pytest.approx(50.0, rel=1e-12)
    assert raised["volume_pl"] == pytest.approx(55.0, rel=1e-12)
    assert stepped["volume_pl"] == pytest.approx(52.5, rel=1e-12)
    speeds = [-t["velocity_m_s"][2] for t in (at_ref, raised, stepped)]
    assert speeds == pytest.approx([1.0, 1.1, 1.05], rel=1e-12)


def test_a_drive_too_low_to_jet_draws_no_droplet(make_rig, shoot):
    _, strobe, camera, _ = make_rig(stage=EXACT_STAGE, strobe={
        "droplet_volume_pl": 10.0, "volume_per_volt_pl": 2.0, "drive_voltage_V": 36.0})
    truth = shoot(strobe, camera).truth
    assert truth["present"] is False and truth["volume_pl"] == 0.0


def test_the_droplet_scene_renders_a_chosen_volume(make_rig):
    _, _, camera, context = make_rig(stage=EXACT_STAGE, camera={"distortion_corner_px": 2.0})
    rects = {v.name: v for v in context.views}
    point = (100.0, -50.0, -500.0)
    truth = camera.droplet_truth(point, volume_pl=8.0)
    assert truth["volume_pl"] == pytest.approx(8.0, rel=1e-12)
    contents = camera.droplet_scene(point, volume_pl=8.0)
    for view in VIEWS:
        assert _darkened_area_px(camera, contents, rects[view]) == pytest.approx(
            truth["droplet_area_px"][view], rel=2e-3)
    with pytest.raises(ValueError, match="volume_pl must be a finite number > 0, got -1"):
        camera.droplet_scene(point, volume_pl=-1.0)
