"""Drop formation against the simulator's own formation truth (issue 16): a droplet joined to
the nozzle by a tail until it breaks off, then trailed by a satellite that falls behind or
catches up and merges (the sim's ``break_off_us``, ``ligament_diameter_um``,
``satellite_volume_pl``, ``satellite_speed_ratio``; configs/sim-formation.yaml).

Measured on that rig (exact calibration, no jitter): attached as the truth at every delay,
the ligament within 0.2 µm of the truth's (10 to 118 µs), the 4 pl satellite within 2 %."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dropwatch.geometry.calibration import Calibration, cube_points_um
from dropwatch.hookspecs import RigContext
from dropwatch.sizing.formation import analyse_formation
from dropwatch.process.formation_timing import detect_break_off, predict_merges
from dropwatch.types import DetectStatus, Polarity, ViewRect, ViewResult
from dropwatch_plugins.sim.devices import SimCamera, SimStage, SimStrobe
from dropwatch_plugins.sim.settings import (SimCameraSettings, SimStageSettings,
                                            SimStrobeSettings)

if "break_off_us" not in SimStrobeSettings.model_fields:
    pytest.skip("the simulator does not draw tails and break-off yet",
                allow_module_level=True)

VIEWS = (ViewRect("real", 0, 0, 320, 480), ViewRect("mirror", 320, 0, 320, 480))
FORMATION = dict(droplet_volume_pl=100.0, break_off_us=120.0, ligament_diameter_um=12.0,
                 satellite_probability=1.0, satellite_count=1, satellite_volume_pl=4.0,
                 satellite_gap_um=60.0, position_jitter_um=0.0)


def rig(**strobe):
    context = RigContext(polarity=Polarity.DARK, views=VIEWS, config_dir=".", seed=2)
    SimStage(SimStageSettings(position_error_um=0.0), context)
    s = SimStrobe(SimStrobeSettings(**{**FORMATION, **strobe}), context)
    camera = SimCamera(SimCameraSettings(), context)
    world = cube_points_um((0, 0, -550), 400)
    zeros = np.zeros((len(world), 2))
    cal = Calibration(P=camera.rig.camera("real").P, Q=camera.rig.camera("mirror").P,
                      world_um=world, uv_real_px=zeros, uv_mirror_px=zeros,
                      rms_px={"real": 0.0, "mirror": 0.0}, error_3d_um=np.zeros(len(world)),
                      condition={})
    return s, camera, cal


def formation_at(strobe, camera, cal, delay_us):
    strobe.set_timing(delay_us, 1.0)
    strobe.fire()
    frame = camera.grab(1.0)
    t = frame.truth
    results = [ViewResult(v, DetectStatus.OK, *t["centres_px"][v]) for v in ("real", "mirror")]
    return frame, analyse_formation(frame.image, VIEWS, results, Polarity.DARK, cal,
                                    t["droplet_um"], t["stage_um"])


def test_attachment_and_ligament_follow_the_tail_until_it_breaks_off():
    strobe, camera, cal = rig(satellite_speed_ratio=0.85)
    delays = (10.0, 30.0, 50.0, 70.0, 90.0, 110.0, 118.0, 122.0, 140.0, 200.0, 400.0)
    attached = []
    for delay in delays:
        frame, form = formation_at(strobe, camera, cal, delay)
        assert form.ok, form.why
        assert form.attached is frame.truth["attached"], delay
        assert form.ligament_length_um == pytest.approx(frame.truth["ligament_length_um"],
                                                        abs=0.5), delay
        attached.append(form.attached)
    b = detect_break_off(delays, attached)
    assert (b.break_off_us, b.uncertainty_us) == (120.0, 2.0)  # between 118 and 122 µs


def test_the_satellite_left_at_break_off_is_found_with_its_volume():
    strobe, camera, cal = rig(satellite_speed_ratio=0.85)
    for delay in (140.0, 300.0, 600.0):
        frame, form = formation_at(strobe, camera, cal, delay)
        truth = frame.truth["satellite_volumes_pl"]
        assert form.count == len(truth) == 1
        assert form.satellites[0].volume_pl == pytest.approx(truth[0], rel=0.05)


@pytest.mark.parametrize("ratio", [0.85, 1.06])
def test_a_merge_predicted_from_two_delays_happens_when_the_sim_merges_them(ratio):
    strobe, camera, cal = rig(satellite_speed_ratio=ratio)
    # 30 and 130 µs after break-off: a satellite catching up is still clear of the droplet in
    # the defocused mirror view (nearer, the two are one blob there and it is not paired)
    (f1, a), (f2, b) = (formation_at(strobe, camera, cal, d) for d in (150.0, 250.0))
    nozzle = np.asarray(f1.truth["stage_um"])
    merge, = predict_merges(a, b, 150.0, 250.0, f1.truth["droplet_um"],
                            f2.truth["droplet_um"], float(nozzle[2]) - 1000.0,
                            main_diameter_um=f2.truth["diameter_um"])
    speed_um_per_us = float(np.linalg.norm(f1.truth["velocity_m_s"]))  # 1 m/s = 1 µm/µs
    assert merge.closing_um_per_us == pytest.approx((ratio - 1.0) * speed_um_per_us,
                                                    abs=0.003)
    if ratio < 1:
        assert not merge.merges_before_landing and math.isinf(merge.time_to_merge_us)
        return
    assert merge.merges_before_landing
    when_us = 250.0 + merge.time_to_merge_us
    before = formation_at(strobe, camera, cal, when_us - 25.0)[0].truth
    after = formation_at(strobe, camera, cal, when_us + 25.0)[0].truth
    assert len(before["satellites_um"]) == 1 and len(after["satellites_um"]) == 0
