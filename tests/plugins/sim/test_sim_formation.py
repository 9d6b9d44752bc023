"""Drop formation on the simulated rig: the spheroid's aspect oscillates and decays after
break-off, a ligament joins the droplet to the nozzle before it, satellites of a set volume
fall behind or catch up and merge; the settings refuse bad values in one line."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dropwatch_plugins.sim.optics import VIEWS
from dropwatch_plugins.sim.render import ViewContent

from dropwatch.config import load_config

from helpers import sim_rig_config

from cli_helpers import config_error

EXACT_STAGE = {"backlash_um": (0.0, 0.0, 0.0), "position_error_um": 0.0}
FLASH_US = 1.0


def _at_mid_flash(t_us: float) -> float:
    """The strobe delay whose mid-flash is ``t_us`` after the pulse."""
    return t_us - FLASH_US / 2.0


def _second_moments_px2(camera, contents, rect) -> tuple[float, float]:
    """(var_u, var_v) of the drawn droplet's shadow in the view, noiseless, capillary left out."""
    renderer = camera.renderer
    background = renderer.render_electrons([])
    shadow = background - renderer.render_electrons([ViewContent(c.view, c.disks)
                                                      for c in contents])
    rows, cols = rect.slices()
    s = shadow[rows, cols].astype(float)
    yy, xx = np.mgrid[rows, cols]
    u0, v0 = (s * xx).sum() / s.sum(), (s * yy).sum() / s.sum()
    return (s * (xx - u0) ** 2).sum() / s.sum(), (s * (yy - v0) ** 2).sum() / s.sum()


def test_the_aspect_oscillates_about_the_rest_shape_after_break_off_and_decays(make_rig,
                                                                                 shoot):
    rest, amplitude, period, decay, t_b = 1.1, 0.2, 40.0, 80.0, 100.0
    _, strobe, camera, _ = make_rig(stage=EXACT_STAGE, strobe={
        "droplet_aspect": rest, "aspect_amplitude": amplitude, "oscillation_period_us": period,
        "oscillation_decay_us": decay, "break_off_us": t_b})

    def aspect(t_us):
        return shoot(strobe, camera, _at_mid_flash(t_us), FLASH_US).truth["aspect"]

    assert aspect(60.0) == pytest.approx(rest, rel=1e-12)  # attached: at rest
    peaks = [aspect(t_b + k * period) / rest - 1.0 for k in range(4)]
    troughs = [aspect(t_b + (k + 0.5) * period) / rest - 1.0 for k in range(3)]
    expected = [amplitude * math.exp(-k * period / decay) for k in range(4)]
    assert peaks == pytest.approx(expected, rel=1e-9)
    assert troughs == pytest.approx([-amplitude * math.exp(-(k + 0.5) * period / decay)
                                     for k in range(3)], rel=1e-9)
    assert aspect(t_b + 20 * decay) == pytest.approx(rest, rel=1e-6)  # decayed
    # The volume is kept while the shape changes.
    frames = [shoot(strobe, camera, _at_mid_flash(t), FLASH_US).truth for t in (100.0, 120.0)]
    assert frames[0]["volume_pl"] == pytest.approx(frames[1]["volume_pl"], rel=1e-12)


@pytest.mark.parametrize("aspect", [0.8, 1.3])
def test_the_drawn_spheroid_is_taller_or_wider_by_its_aspect(make_rig, aspect):
    _, _, camera, context = make_rig(stage=EXACT_STAGE)
    rects = {v.name: v for v in context.views}
    point = (0.0, 0.0, -550.0)
    truth = camera.droplet_truth(point, aspect=aspect, pulse_width_us=0.0)
    contents = camera.droplet_scene(point, aspect=aspect, pulse_width_us=0.0)
    for view in VIEWS:
        var_u, var_v = _second_moments_px2(camera, contents, rects[view])
        sigma2 = truth["blur_sigma_px"][view] ** 2 + 1.0 / 12.0
        # A uniform ellipse has variance (semi-axis)²/4 along each axis; the blur adds σ², the
        # pixels 1/12 px².
        measured = math.sqrt((var_v - sigma2) / (var_u - sigma2))
        assert measured == pytest.approx(aspect, rel=2e-3), view
        width, height = truth["droplet_extent_px"][view]
        assert height / width == pytest.approx(aspect, rel=1e-3), view


def test_a_ligament_joins_the_droplet_to_the_nozzle_before_break_off_only(make_rig, shoot):
    _, strobe, camera, _ = make_rig(stage=EXACT_STAGE, strobe={
        "break_off_us": 300.0, "ligament_diameter_um": 10.0, "droplet_volume_pl": 60.0})
    for t_us, attached in ((200.0, True), (400.0, False)):
        f = shoot(strobe, camera, _at_mid_flash(t_us), FLASH_US)
        truth = f.truth
        assert truth["attached"] is attached and truth["break_off_us"] == 300.0
        assert truth["volume_pl"] == pytest.approx(60.0, rel=1e-12)  # not the tail's liquid
        top_z = truth["droplet_um"][2] + truth["semi_axes_um"][1]
        below_tip_um = truth["stage_um"][2] - top_z
        if attached:
            # Nearly vertical: its length is the tip-to-top distance, a little over the drop.
            assert below_tip_um < truth["ligament_length_um"] < below_tip_um * 1.001
        else:
            assert truth["ligament_length_um"] == 0.0
        # Half-way between the nozzle tip and the droplet, in the direct view: dark on the
        # tail, the backlight once it has broken off.
        tip = np.array(truth["nozzle_tip_px"]["real"])
        drop = np.array(truth["centres_px"]["real"])
        u, v = np.rint((tip + drop) / 2.0).astype(int)
        grey = float(np.asarray(f.image, dtype=float)[v - 1:v + 2, u - 1:u + 2].min())
        ground = float(np.median(np.asarray(f.image, dtype=float)[v - 2:v + 3, u - 30:u - 20]))
        if attached:
            assert grey < 0.5 * ground, (grey, ground)
        else:
            assert grey > 0.9 * ground, (grey, ground)


SATELLITES = {"satellite_probability": 1.0, "satellite_count": 1, "satellite_volume_pl": 4.0,
              "break_off_us": 100.0}


def _gap_um(truth) -> float:
    return float(np.linalg.norm(np.subtract(truth["droplet_um"], truth["satellites_um"][0])))


def test_a_slow_satellite_falls_behind_between_two_delays(make_rig, shoot, blob_centroid):
    _, strobe, camera, _ = make_rig(stage=EXACT_STAGE, strobe={
        **SATELLITES, "satellite_gap_um": 50.0, "satellite_speed_ratio": 0.8})
    early, late = (shoot(strobe, camera, _at_mid_flash(t), FLASH_US) for t in (300.0, 600.0))
    speed_um_per_us = float(np.linalg.norm(early.truth["velocity_m_s"]))
    # It left the break-off 50 µm behind and falls back by (1 − 0.8)·speed per µs since.
    assert _gap_um(early.truth) == pytest.approx(50.0 + 0.2 * speed_um_per_us * 200.0, rel=1e-9)
    assert _gap_um(late.truth) == pytest.approx(50.0 + 0.2 * speed_um_per_us * 500.0, rel=1e-9)
    for f in (early, late):
        assert f.truth["satellite_volumes_pl"] == [4.0]
        # It is drawn where the truth says.
        sat_px = camera.centres_px(f.truth["satellites_um"][0])["real"]
        assert blob_centroid(f.image, sat_px, half=8) == pytest.approx(sat_px, abs=0.1)


def test_a_fast_satellite_catches_up_and_merges_into_the_droplet(make_rig, shoot):
    _, strobe, camera, _ = make_rig(stage=EXACT_STAGE, strobe={
        **SATELLITES, "droplet_volume_pl": 100.0, "satellite_gap_um": 100.0,
        "satellite_speed_ratio": 1.5})
    early, late = (shoot(strobe, camera, _at_mid_flash(t), FLASH_US).truth
                   for t in (150.0, 400.0))
    speed_um_per_us = float(np.linalg.norm(early["velocity_m_s"]))
    assert _gap_um(early) == pytest.approx(100.0 - 0.5 * speed_um_per_us * 50.0, rel=1e-9)
    assert early["volume_pl"] == pytest.approx(100.0, rel=1e-12)
    assert early["satellite_volumes_pl"] == [4.0] and early["satellites"] == 1
    # 150 µs later it would be 50 µm ahead: it reached the droplet and is part of it.
    assert late["satellites_um"] == [] and late["satellites"] == 0
    assert late["satellite_volumes_pl"] == []
    assert late["volume_pl"] == pytest.approx(104.0, rel=1e-12)
    for view in VIEWS:  # drawn as the merged droplet: area ∝ volume^(2/3)
        assert late["droplet_area_px"][view] / early["droplet_area_px"][view] == pytest.approx(
            1.04 ** (2.0 / 3.0), rel=1e-3)


def test_a_speed_ratio_of_one_keeps_the_fixed_gap_behind_the_droplet(make_rig, shoot):
    _, strobe, camera, _ = make_rig(stage=EXACT_STAGE, strobe={
        "satellite_probability": 1.0, "satellite_count": 2, "satellite_gap_um": 80.0})
    for t_us in (300.0, 700.0):
        truth = shoot(strobe, camera, _at_mid_flash(t_us), FLASH_US).truth
        gaps = [np.linalg.norm(np.subtract(truth["droplet_um"], s))
                for s in truth["satellites_um"]]
        assert gaps == pytest.approx([80.0, 160.0], rel=1e-9)




@pytest.mark.parametrize("key, value, why", [
    ("droplet_volume_pl", 0.0, "greater than 0"),
    ("volume_per_volt_pl", float("nan"), "finite"),
    ("droplet_aspect", -1.0, "greater than 0"),
    ("aspect_amplitude", 1.0, "less than 1"),
    ("oscillation_period_us", 0.0, "greater than 0"),
    ("oscillation_decay_us", -5.0, "greater than 0"),
    ("break_off_us", -1.0, "greater than or equal to 0"),
    ("ligament_diameter_um", 0.0, "greater than 0"),
    ("satellite_volume_pl", -2.0, "greater than 0"),
    ("satellite_speed_ratio", 0.0, "greater than 0"),
    ("satellite_speed_ratio", "fast", "valid number"),
])
def test_the_formation_settings_refuse_bad_values_in_one_line(registry, key, value, why):
    data = sim_rig_config()
    data["strobe"][key] = value
    msg = config_error(registry, data)
    assert msg.startswith(f"rig.yaml: strobe.{key}: ") and why in msg, msg


def test_the_formation_config_films_a_tail_break_off_and_a_slow_satellite(repo_root, registry,
                                                                          make_rig, shoot):
    config = load_config(repo_root / "configs" / "sim-formation.yaml", registry)
    strobe_settings = config.plugins["strobe"].settings.model_dump()
    _, strobe, camera, _ = make_rig(stage=EXACT_STAGE, strobe=strobe_settings,
                                    camera=config.plugins["camera"].settings.model_dump())
    tail, early, late = (shoot(strobe, camera, _at_mid_flash(t), FLASH_US).truth
                         for t in (80.0, 400.0, 700.0))
    assert tail["attached"] and tail["ligament_length_um"] > 10.0 and tail["satellites"] == 0
    assert not early["attached"] and early["volume_pl"] == pytest.approx(100.0, rel=1e-12)
    # The gaps the config's comment promises, to the position jitter.
    assert _gap_um(early) == pytest.approx(102.0, abs=1.5)
    assert _gap_um(late) == pytest.approx(147.0, abs=1.5)
    assert early["satellite_volumes_pl"] == [4.0]
