"""The sweep's parts (issue 16): the sim strobe exposes its drive voltage through the
``dropwatch_sweep_settings`` hook, a sweep puts the setting back however its steps went, a
step the device refuses is that step's message, and the reference flight traces the nozzle."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dropwatch.api import SweepSetting, hookimpl
from dropwatch.config import load_yaml, parse_config
from dropwatch.geometry.calibration import Calibration, cube_points_um
from dropwatch.monitor.rig import build_rig
from dropwatch.monitor.sweep import SweepError, SweepPlan, Sweeper, sweep_settings
from dropwatch.plugin_host import build_registry, make_plugin_manager


def exact_calibration(rig) -> Calibration:
    """The simulated rig's own projections, in its world frame."""
    cams = rig.camera.rig
    world = cube_points_um((0, 0, -550), 400)
    zeros = np.zeros((len(world), 2))
    return Calibration(P=cams.camera("real").P, Q=cams.camera("mirror").P, world_um=world,
                       uv_real_px=zeros, uv_mirror_px=zeros, rms_px={"real": 0, "mirror": 0},
                       error_3d_um=np.zeros(len(world)), condition={})


@pytest.fixture
def sim(tmp_path):
    pm = make_plugin_manager()
    registry = build_registry(pm)
    data, _ = load_yaml(None)
    data["camera"]["distortion_corner_px"] = 0.0  # the exact calibration has no lens
    rig = build_rig(parse_config(data, registry, "rig.yaml"), registry)
    yield pm, rig, exact_calibration(rig)
    rig.close()


def plan(**kw) -> SweepPlan:
    return SweepPlan(**{"delays_us": (), "drive_V": (), "frames": 1, "pulse_width_us": 2.0,
                        "pair_delays_us": (400.0, 700.0), **kw})


def test_the_sim_strobe_exposes_its_drive_voltage_to_a_sweep(sim):
    pm, rig, _ = sim
    settings = sweep_settings(pm, {"stage": rig.stage, "strobe": rig.strobe,
                                   "camera": rig.camera})
    assert list(settings) == ["drive_voltage_V"]
    drive = settings["drive_voltage_V"]
    assert drive.get() == 42.0
    drive.set(44.5)
    assert drive.get() == 44.5 and rig.strobe.world.flight.fall_speed_m_s() == pytest.approx(
        1.0 + 0.05 * 2.5)


def test_two_plugins_exposing_one_setting_is_an_error(sim):
    _, rig, _ = sim

    class Twice:
        @hookimpl
        def dropwatch_sweep_settings(self, role, obj):
            if role == "strobe":
                return [SweepSetting("drive_voltage_V", "again", lambda v: None, lambda: 0.0)]

    pm = make_plugin_manager([Twice()])
    with pytest.raises(SweepError, match="two plugins expose the sweep setting"):
        sweep_settings(pm, {"strobe": rig.strobe})


def test_the_reference_flight_traces_the_nozzle_and_the_landing(sim):
    _, rig, cal = sim
    ref = Sweeper(rig, cal, plan(frames=2, standoff_um=1000.0)).reference()
    nozzle = rig.camera.world.stage.actual_um
    assert np.linalg.norm(ref.tip_um - nozzle) < 2.0  # traced back from 400 µs
    assert np.linalg.norm(ref.velocity_m_s) == pytest.approx(1.0, rel=0.005)
    assert ref.landing_us == pytest.approx(1000.0 / np.linalg.norm(ref.velocity_m_s) * 0.995,
                                           rel=0.01)  # gravity shortens it by ~0.5 %


def test_a_refused_step_is_its_rows_message_and_the_setting_is_put_back(sim):
    pm, rig, cal = sim
    drive = sweep_settings(pm, {"strobe": rig.strobe})["drive_voltage_V"]
    sweeper = Sweeper(rig, cal, plan(drive_V=(40.0, math.nan, 44.0)))
    result = sweeper.run(sweeper.reference(), drive)
    rows = result.rows
    assert [r["drive_voltage_V"] for r in rows][::2] == [40.0, 44.0]
    assert rows[1]["frames"] == 0 and "drive_voltage_V nan" in rows[1]["message"]
    assert rows[0]["speed_m_s"] < rows[2]["speed_m_s"]
    assert drive.get() == 42.0


def test_the_setting_is_put_back_when_a_step_raises(sim):
    pm, rig, cal = sim
    drive = sweep_settings(pm, {"strobe": rig.strobe})["drive_voltage_V"]
    sweeper = Sweeper(rig, cal, plan(drive_V=(40.0, 44.0)))
    ref = sweeper.reference()

    def interrupted(delay_us):
        raise KeyboardInterrupt

    sweeper.shoot = interrupted
    with pytest.raises(KeyboardInterrupt):
        sweeper.run(ref, drive)
    assert drive.get() == 42.0


def test_no_droplet_at_the_monitor_delays_is_a_sweep_error(sim):
    _, rig, cal = sim
    rig.strobe.world.flight = rig.strobe.world.flight.__class__(missing_probability=1.0)
    with pytest.raises(SweepError, match="no droplet was located at both monitor delays"):
        Sweeper(rig, cal, plan(frames=2)).reference()
