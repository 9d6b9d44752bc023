"""A droplet whose triangulation fails is never ``ok`` (issue 15): a non-finite centroid, a
calibration that cannot intersect the rays, or rays that are parallel give ``unlocated``, no
position, and a ``detector_failure`` event naming the centroids; the loop records it as such."""

import dataclasses
import json
import math
import sqlite3

import numpy as np
import pytest

from dropwatch.config import ToleranceSection
from dropwatch.geometry import stereo
from dropwatch.geometry.calibration import CalibratedPair, cube_points_um, fit_calibration
from dropwatch.monitor.locate import locate
from dropwatch.monitor.tolerance import cycle_events
from dropwatch.types import DetectStatus, DropletStatus, EventKind, Frame, ViewResult

from scripted_loop import P, Q, make_monitor

FRAME = Frame(np.zeros((4, 4), np.uint8), index=7, t_s=1.0, delay_us=400.0)
X_UM = np.array([10.0, -20.0, 30.0])


@pytest.fixture(scope="module")
def cal():
    world = cube_points_um((0, 0, 0), 400)
    return fit_calibration(world, stereo.project(P, world), stereo.project(Q, world))


def results(uv_real, uv_mirror):
    return [ViewResult("real", DetectStatus.OK, *map(float, uv_real)),
            ViewResult("mirror", DetectStatus.OK, *map(float, uv_mirror))]


def seen(M_real=P, M_mirror=Q):
    return results(stereo.project(M_real, X_UM), stereo.project(M_mirror, X_UM))


def test_a_droplet_seen_in_both_views_is_located(cal):
    d = locate(seen(), cal.pair(), cycle=3, frame=FRAME)
    assert d.status is DropletStatus.OK
    assert np.allclose(d.position_um, X_UM, atol=1e-6) and d.residual_px < 1e-6


@pytest.mark.parametrize("u_px", [math.nan, math.inf])
def test_a_non_finite_centroid_with_an_ok_status_is_unlocated(cal, u_px):
    # a detector plugin's bug: status ok, centroid not a number
    d = locate(results((u_px, 240.0), stereo.project(Q, X_UM)), cal.pair(), cycle=3,
               frame=FRAME)
    assert d.status is DropletStatus.UNLOCATED
    assert all(math.isnan(v) for v in (d.x_um, d.y_um, d.z_um, d.residual_px))


def test_a_calibration_with_nan_in_P_gives_unlocated_droplets(cal):
    P_nan = cal.P.copy()
    P_nan[0, 0] = math.nan
    d = locate(seen(), dataclasses.replace(cal, P=P_nan).pair(), cycle=3, frame=FRAME)
    assert d.status is DropletStatus.UNLOCATED and math.isnan(d.x_um)


def test_parallel_rays_are_unlocated_not_a_far_away_point(cal):
    # Q = P and one pixel in both: the two rays are one; the solver's determinant is rounding
    d = locate(seen(P, P), CalibratedPair(cal.P, cal.P), cycle=3, frame=FRAME)
    assert d.status is DropletStatus.UNLOCATED and math.isnan(d.z_um)


def test_an_unlocated_droplet_raises_a_detector_failure_naming_its_centroids(cal):
    d = locate(results((math.nan, 240.0), (300.0, 200.0)), cal.pair(), cycle=3, frame=FRAME)
    tolerance = ToleranceSection(box_um={"x": (-1.0, 1.0)}, speed_m_s=(0.9, 1.1))
    (event,) = cycle_events([d], None, tolerance, cycle=3, t_s=1.0)
    assert event.kind is EventKind.DETECTOR_FAILURE
    assert event.message == ("at 400 µs: the centroids real (nan, 240) px, mirror (300, 200) px "
                             "triangulate to no finite position")
    assert event.details["status"] == "unlocated"
    assert event.details["centres_px"] == {"real": [None, 240.0], "mirror": [300.0, 200.0]}
    json.dumps(event.details, allow_nan=False)  # plain JSON for every alarm target


def test_the_loop_records_unlocated_droplets_and_alarms_without_a_position(tmp_path):
    monitor, recorder, alarm = make_monitor(tmp_path, box={"x": (-5.0, 5.0)})
    # the loop's pair from a calibration made wrong in memory (a file like it is refused)
    world = cube_points_um((0, 0, 0), 400)
    bad = fit_calibration(world, stereo.project(P, world), stereo.project(Q, world))
    P_nan = bad.P.copy()
    P_nan[1, 1] = math.nan
    monitor.pair = dataclasses.replace(bad, P=P_nan).pair()
    stats = monitor.run(3)
    monitor.dispatcher.close()
    monitor.flush()
    recorder.close()
    assert stats.located == 0 and stats.droplets == 6
    kinds = [e.kind for e in alarm.events if e.kind is not EventKind.LINK_LOST]
    assert kinds == [EventKind.DETECTOR_FAILURE] * 6  # one per droplet, none out of tolerance
    db = sqlite3.connect(tmp_path / "run.sqlite")
    rows = db.execute("SELECT status, x_um, y_um, z_um FROM droplets").fetchall()
    assert rows == [("unlocated", None, None, None)] * 6
    assert db.execute("SELECT count(*) FROM cycles WHERE vx_m_s IS NOT NULL").fetchone() == (0,)


def test_measure_never_writes_an_ok_row_without_a_position(cal):
    from dropwatch.monitor.rig import Rig
    from dropwatch.offline.measure_dataset import measure_row
    from dropwatch.storage.datasets import Row
    from dropwatch.types import Polarity, ViewRect

    class Camera:
        def grab(self, timeout_s):
            return dataclasses.replace(FRAME, source="f.png")

    class Detector:  # ok in both views, but the real centroid is not a number
        def detect(self, image, views, polarity):
            return results((math.nan, 240.0), (300.0, 200.0))

    views = (ViewRect("real", 0, 0, 2, 4), ViewRect("mirror", 2, 0, 2, 4))
    rig = Rig(stage=None, strobe=None, camera=Camera(), detector=Detector(), alarms=[],
              polarity=Polarity.DARK, views=views)
    row = Row(line=2, image="f.png", stage_um=(0.0, 0.0, 0.0), delay_us=400.0)
    out = measure_row(rig, row, cal, cal.pair(), timeout_s=1.0)
    assert out["status"] == "unlocated" and out["status_real"] == "ok"
    assert (out["x_um"], out["y_um"], out["z_um"]) == ("", "", "") and "error_um" not in out
    assert out["message"] == ("the centroids real (nan, 240) px, mirror (300, 200) px "
                              "triangulate to no finite position")
