"""Drop formation (issue 16): satellites found in both views of the simulated rig, paired,
triangulated, sized blur-invariantly and placed behind the main droplet; a droplet still on the
nozzle is attached; a ligament's length on a rendered tail.

The calibration is the simulated rig's own exact projections (no lens distortion), so the
satellites' positions compare with the simulator's truth in its world frame. Satellite volume
bound, measured on 40 satellites of 15 µm (6 px; 1.77 pl) at four delays: mean error −0.1 %,
mean absolute 1.8 %, largest 5.9 %; the image noise alone gives ~2 % σ at this size (the
integrated contrast sums ~900 pixels of the mirror view's blur reach). Positions within
0.54 µm of the truth, pair residuals under 0.1 px."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dropwatch.geometry.calibration import Calibration, cube_points_um
from dropwatch.hookspecs import RigContext
from dropwatch.sizing.formation import analyse_formation
from dropwatch.sizing.formation_blobs import find_blobs, relative_signal, thread_px
from dropwatch.types import DetectStatus, Polarity, ViewRect, ViewResult
from dropwatch_plugins.sim.devices import SimCamera, SimStage, SimStrobe
from dropwatch_plugins.sim.settings import (SimCameraSettings, SimStageSettings,
                                            SimStrobeSettings)
from dropwatch_plugins.sim.shadowgraph import Shadowgraph, render_shadowgraph

VIEWS = (ViewRect("real", 0, 0, 320, 480), ViewRect("mirror", 320, 0, 320, 480))
SAT_UM = 15.0
SAT_PL = math.pi / 6 * SAT_UM**3 / 1000
GAP_UM = 80.0


def sim_rig(polarity=Polarity.DARK, **strobe):
    context = RigContext(polarity=polarity, views=VIEWS, config_dir=".", seed=5)
    stage = SimStage(SimStageSettings(), context)
    strobe_ = SimStrobe(SimStrobeSettings(satellite_diameter_um=SAT_UM,
                                          satellite_gap_um=GAP_UM, **strobe), context)
    camera = SimCamera(SimCameraSettings(), context)
    rig = camera.rig
    world = cube_points_um((0, 0, -550), 400)
    cal = Calibration(P=rig.camera("real").P, Q=rig.camera("mirror").P, world_um=world,
                      uv_real_px=np.zeros((len(world), 2)), uv_mirror_px=np.zeros((len(world), 2)),
                      rms_px={"real": 0.0, "mirror": 0.0}, error_3d_um=np.zeros(len(world)),
                      condition={})
    return stage, strobe_, camera, cal


def shoot(strobe, camera, delay_us):
    strobe.set_timing(delay_us, 1.0)
    strobe.fire()
    frame = camera.grab(1.0)
    centres = frame.truth["centres_px"]
    results = [ViewResult(v, DetectStatus.OK, *centres[v]) for v in ("real", "mirror")]
    return frame, results


@pytest.fixture(scope="module")
def with_satellites():
    _, strobe, camera, cal = sim_rig(satellite_probability=1.0, satellite_count=2)
    out = []
    for delay in (300, 450, 600, 800) * 5:
        frame, results = shoot(strobe, camera, delay)
        form = analyse_formation(frame.image, VIEWS, results, Polarity.DARK, cal,
                                 frame.truth["droplet_um"], frame.truth["stage_um"])
        out.append((frame, form))
    return out


def test_every_satellite_is_found_in_both_views_paired_and_placed(with_satellites):
    for frame, form in with_satellites:
        assert form.ok, form.why
        assert form.count == 2 and form.unpaired == 0, (frame.delay_us, form)
        truth = sorted(frame.truth["satellites_um"], key=lambda p: -p[2])  # nearest: lowest
        for sat, true in zip(sorted(form.satellites, key=lambda s: -s.position_um[2]),
                             sorted(truth, key=lambda p: -p[2])):
            assert np.linalg.norm(np.subtract(sat.position_um, true)) < 1.0
            assert sat.residual_px < 0.25 and sat.views == ("real", "mirror")


def test_each_satellite_is_its_gap_behind_the_main_droplet(with_satellites):
    for _, form in with_satellites:
        behind = [s.distance_behind_um for s in form.satellites]
        assert behind == pytest.approx([GAP_UM, 2 * GAP_UM], abs=1.0)


def test_satellite_volume_is_within_its_bound_of_the_truth(with_satellites):
    errors = np.array([s.volume_pl / SAT_PL - 1 for _, f in with_satellites
                       for s in f.satellites])
    assert errors.size == 40
    assert abs(errors.mean()) < 0.015 and np.abs(errors).mean() < 0.025, errors
    assert np.abs(errors).max() < 0.08, errors
    for _, form in with_satellites:
        assert form.satellite_volume_pl == pytest.approx(
            sum(s.volume_pl for s in form.satellites))
        # the noise σ it states is the size of the scatter seen
        assert all(0.005 * SAT_PL < s.volume_se_pl < 0.05 * SAT_PL for s in form.satellites)


def test_a_droplet_without_satellites_has_none_and_no_satellite_volume():
    _, strobe, camera, cal = sim_rig(satellite_probability=0.0)
    for delay in (300, 700):
        frame, results = shoot(strobe, camera, delay)
        form = analyse_formation(frame.image, VIEWS, results, Polarity.DARK, cal,
                                 frame.truth["droplet_um"], frame.truth["stage_um"])
        assert form.ok and form.count == 0 and form.satellite_volume_pl == 0.0
        assert form.attached is False and form.ligament_length_um == 0.0


def test_a_droplet_on_the_nozzle_is_attached_and_one_clear_of_it_is_not():
    _, strobe, camera, cal = sim_rig()
    found = {}
    for delay in (20.0, 70.0):  # 60 µm droplet at 1 m/s: its top inside the tip, then 40 µm off
        frame, results = shoot(strobe, camera, delay)
        form = analyse_formation(frame.image, VIEWS, results, Polarity.DARK, cal,
                                 frame.truth["droplet_um"], frame.truth["stage_um"])
        found[delay] = form
    assert found[20.0].attached is True and found[70.0].attached is False
    assert found[70.0].count == 0  # the capillary is not a satellite


def test_without_the_nozzle_tip_satellites_are_still_found_but_attachment_is_unknown(
        with_satellites):
    frame, _ = with_satellites[0]
    _, _, _, cal = sim_rig()
    centres = frame.truth["centres_px"]
    results = [ViewResult(v, DetectStatus.OK, *centres[v]) for v in ("real", "mirror")]
    form = analyse_formation(frame.image, VIEWS, results, Polarity.DARK, cal,
                             frame.truth["droplet_um"], None)
    assert form.count == 2 and form.attached is None and math.isnan(form.ligament_length_um)


def test_a_main_droplet_not_found_in_a_view_is_why_there_is_no_formation(with_satellites):
    frame, _ = with_satellites[0]
    _, _, _, cal = sim_rig()
    results = [ViewResult("real", DetectStatus.OK, 100.0, 100.0),
               ViewResult("mirror", DetectStatus.NONE)]
    form = analyse_formation(frame.image, VIEWS, results, Polarity.DARK, cal, (0, 0, -500),
                             None)
    assert not form.ok and "mirror view" in form.why and form.count == 0


def tail_length_px(scene: Shadowgraph) -> float:
    """The ligament as the formation measures it: how much further the image holds walking up
    from the droplet's centre than walking down."""
    image, _ = render_shadowgraph(scene, seed=3)
    rect = ViewRect("real", 0, 0, 640, 480)
    signal, noise, _ = relative_signal(image.astype(float), Polarity.DARK)
    c, r = int(scene.u_px), int(scene.v_px)
    vb = find_blobs(signal, noise, rect, float(signal[r - 5:r + 6, c - 5:c + 6].mean()), 8)
    centre = (scene.u_px, scene.v_px)
    up = thread_px(vb, centre, (scene.u_px, 0.0))
    down = thread_px(vb, centre, (scene.u_px, 479.0))
    assert down == pytest.approx(scene.diameter_px / 2, abs=0.1)  # the half-contrast edge
    return up - down


@pytest.mark.parametrize("length_px", [12.0, 40.0, 90.0])
def test_ligament_length_on_a_rendered_tail(length_px):
    # measured: 0.5 px short, where the tail's 3 px wide end fades under its 1.2 px blur
    scene = Shadowgraph(u_px=320.4, v_px=300.0, diameter_px=50.0, ligament_px=length_px,
                        ligament_width_px=6.0, spot_fraction=0.0, vignetting=0.1)
    assert tail_length_px(scene) == pytest.approx(length_px, abs=0.75)


def test_a_droplet_without_a_tail_has_no_ligament_run():
    scene = Shadowgraph(u_px=320.4, v_px=300.0, diameter_px=50.0, spot_fraction=0.0,
                        vignetting=0.1)
    assert tail_length_px(scene) == pytest.approx(0.0, abs=0.1)


def test_a_satellite_merged_with_the_droplet_in_the_blurred_view_is_placed_by_the_sharp_one():
    # 45 µm behind: 7.5 µm (3 px) between the two edges, one blob under the mirror's σ ≈ 3 px
    errors = []
    for seed_delay in (350.0, 500.0, 650.0):
        _, strobe, camera, cal = sim_rig(satellite_probability=1.0, satellite_count=1)
        strobe.world.flight = strobe.world.flight.__class__(
            **{**strobe.world.flight.__dict__, "satellite_gap_um": 45.0})
        frame, results = shoot(strobe, camera, seed_delay)
        form = analyse_formation(frame.image, VIEWS, results, Polarity.DARK, cal,
                                 frame.truth["droplet_um"], frame.truth["stage_um"])
        assert form.count == 1 and form.unpaired == 0, form
        sat = form.satellites[0]
        assert sat.views == ("real",) and math.isnan(sat.diameter_mirror_um)
        assert np.linalg.norm(np.subtract(sat.position_um, frame.truth["satellites_um"][0])) < 0.5
        assert sat.distance_behind_um == pytest.approx(45.0, abs=0.5)
        errors.append(sat.volume_pl / SAT_PL - 1)
    assert np.abs(errors).max() < 0.06, errors  # measured: −2.4, −2.3, +0.5 %


def test_satellites_of_a_front_lit_rig_are_found_and_sized():
    # bright droplets on a dark ground (ground 10 grey): measured within 1.2 % of the truth
    _, strobe, camera, cal = sim_rig(Polarity.BRIGHT, satellite_probability=1.0,
                                     satellite_count=2)
    errors = []
    for delay in (300.0, 450.0, 600.0, 800.0):
        frame, results = shoot(strobe, camera, delay)
        form = analyse_formation(frame.image, VIEWS, results, Polarity.BRIGHT, cal,
                                 frame.truth["droplet_um"], frame.truth["stage_um"])
        assert form.count == 2 and form.unpaired == 0 and form.attached is False
        errors += [s.volume_pl / SAT_PL - 1 for s in form.satellites]
    assert np.abs(errors).max() < 0.04, errors
