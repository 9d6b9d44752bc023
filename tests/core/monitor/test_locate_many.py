"""Many droplets in one frame, end to end: the fast detector's detect_all on a head's frame
(rendered through the sim camera's renderer), the two views' correspondence through the
calibration with the nozzle row as the prior, the attribution to nozzles, and what locate_all
reports for each fired nozzle: ok, missing, ambiguous, undetected, and the strays."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from benchmarks.head_frames import HeadCamera, diagonal_head
from dropwatch.geometry.correspondence import correspond
from dropwatch.head.attribution import attribute
from dropwatch.monitor.locate_many import FrameDroplets, detect_all_views, locate_all
from dropwatch.plugin_host import build_registry, make_plugin_manager
from dropwatch.types import DetectStatus, DropletStatus, Frame, Polarity, ViewResult
from dropwatch_plugins.detectors.fast import FastDetector

FLIGHT_UM = np.array([0.0, 0.0, -550.0])
REFERENCE_UM = (0.0, 0.0, 0.0)
FRAME = Frame(image=None, index=7, t_s=1.0, delay_us=550.0)
# the single droplet's position accuracy on the sim rig is a few tenths of a µm
POSITION_UM = 0.5


@pytest.fixture(scope="module")
def cam():
    return HeadCamera(build_registry(make_plugin_manager()))


@pytest.fixture(scope="module")
def detector(cam):
    return FastDetector(None, cam.context)


def run(cam, detector, layout, droplets_um, fired=None, seed=0, **locate) -> FrameDroplets:
    nozzles = layout.positions_um(REFERENCE_UM)
    image = cam.shoot(nozzles, droplets_um, np.random.default_rng(seed)).image
    per_view = detect_all_views(detector, image, cam.views, Polarity.DARK)
    return locate_all(per_view, cam.pair, layout, REFERENCE_UM, fired or layout.ids, cycle=3,
                      frame=FRAME, **locate)


def test_a_45_degree_row_is_paired_and_attributed_for_every_droplet(cam, detector):
    """All six droplets of a 45° row lie on one epipolar row: the nozzle prior pairs each with
    its own partner, every fired nozzle gets its droplet, at its true position."""
    layout = diagonal_head(1, 6, 150.0)
    drops = layout.positions_um(REFERENCE_UM) + FLIGHT_UM
    out = run(cam, detector, layout, drops)
    assert [d.nozzle for d in out.droplets] == list(layout.ids)
    assert [d.status for d in out.droplets] == [DropletStatus.OK] * 6
    for d, truth in zip(out.droplets, drops):
        assert np.linalg.norm(d.position_um - truth) < POSITION_UM, (d.nozzle, d.position_um)
        assert [v.view for v in d.views] == ["real", "mirror"] and all(v.ok for v in d.views)
        assert (d.cycle, d.frame_index, d.delay_us) == (3, 7, 550.0)
        assert d == dataclasses.replace(d)  # a whole Droplet, every field set
    assert out.strays == () and out.ambiguities == ()


def test_the_epipolar_gate_alone_cannot_pair_the_row_the_prior_does(cam):
    """The same row from exact centres: every real droplet passes the epipolar gate with every
    mirror droplet (one height), so without the prior every pairing is open; with it each
    real droplet i pairs with mirror droplet i."""
    layout = diagonal_head(1, 6, 150.0)
    nozzles = layout.positions_um(REFERENCE_UM)
    drops = nozzles + FLIGHT_UM
    real, mirror = cam.rig.image_px("real", drops), cam.rig.image_px("mirror", drops)
    order = np.random.default_rng(0).permutation(6)  # the mirror view's list in its own order
    _, residual = cam.pair.triangulate(np.repeat(real, 6, axis=0), np.tile(mirror, (6, 1)))
    assert np.all(residual < 1.0)  # all 36 pairings pass a 1 px gate
    c = correspond(cam.pair, real, mirror[order], nozzles, prior_radius_um=60.0)
    assert c.ambiguities == ()
    assert sorted(map(tuple, c.pairs)) == [(i, int(np.flatnonzero(order == i)[0]))
                                           for i in range(6)]
    assert np.all(c.nozzle == c.pairs[:, 0])
    assert np.allclose(c.position_um[np.argsort(c.pairs[:, 0])], drops, atol=0.01)


def test_a_row_end_on_in_the_mirror_view_is_reported_ambiguous_not_guessed(cam, detector):
    """A row along X (0°) is end-on in the mirror view: its droplets overlap there as one. Each
    of those nozzles is ambiguous, one line names them all and says why; none is located."""
    layout = diagonal_head(1, 4, 150.0, direction_deg=0.0)
    drops = layout.positions_um(REFERENCE_UM) + FLIGHT_UM
    out = run(cam, detector, layout, drops)
    assert [d.status for d in out.droplets] == [DropletStatus.AMBIGUOUS] * 4
    assert all(math.isnan(d.x_um) for d in out.droplets)
    assert len(out.ambiguities) == 1 and out.ambiguities[0].startswith("A1, A2, A3, A4:")
    assert "end-on" in out.ambiguities[0] and "mirror view" in out.ambiguities[0]
    assert out.strays == ()


def test_a_misdirected_droplet_is_attributed_to_its_own_nozzle(cam, detector):
    """A3 jets 1.5° off the vertical (14 µm at the droplet, a tenth of the pitch): it still
    traces back to A3, at its true position; its neighbours are unaffected."""
    layout = diagonal_head(1, 5, 150.0)
    drops = layout.positions_um(REFERENCE_UM) + FLIGHT_UM
    tilt = 550.0 * math.tan(math.radians(1.5))
    drops[2] += (tilt / math.sqrt(2), -tilt / math.sqrt(2), 0.0)  # across the row
    out = run(cam, detector, layout, drops)
    assert [d.status for d in out.droplets] == [DropletStatus.OK] * 5
    a3 = out.droplets[2]
    assert a3.nozzle == "A3" and np.linalg.norm(a3.position_um - drops[2]) < POSITION_UM


def test_a_dead_nozzle_is_missing_and_a_stray_droplet_is_a_stray(cam, detector):
    """A2 jets nothing: its droplet is ``missing``; a droplet far from every fired nozzle (one
    not fired, 300 µm off the row) is located and reported as a stray, attributed to none."""
    layout = diagonal_head(1, 4, 150.0)
    drops = layout.positions_um(REFERENCE_UM) + FLIGHT_UM
    stray = np.array([300.0, -100.0, -380.0])
    out = run(cam, detector, layout, np.vstack([drops[[0, 2, 3]], stray]))
    assert [(d.nozzle, d.status) for d in out.droplets] == [
        ("A1", DropletStatus.OK), ("A2", DropletStatus.MISSING), ("A3", DropletStatus.OK),
        ("A4", DropletStatus.OK)]
    assert len(out.strays) == 1 and out.strays[0].nozzle == ""
    assert out.strays[0].status is DropletStatus.OK
    assert np.linalg.norm(out.strays[0].position_um - stray) < POSITION_UM


def test_a_detector_fault_makes_every_fired_nozzle_not_ok_with_the_reason(cam):
    """detect_all raising is one frame's problem: every fired nozzle's droplet is
    ``undetected`` and carries the detector's message, in fired order."""

    class Broken:
        def detect_all(self, image, views, polarity):
            raise RuntimeError("sensor link dropped")

    layout = diagonal_head(1, 3, 150.0)
    per_view = detect_all_views(Broken(), np.zeros((480, 640), np.uint8), cam.views,
                                Polarity.DARK)
    out = locate_all(per_view, cam.pair, layout, REFERENCE_UM, ("A3", "A1"), cycle=0,
                     frame=FRAME)
    assert [d.nozzle for d in out.droplets] == ["A3", "A1"]
    for d in out.droplets:
        assert d.status is DropletStatus.UNDETECTED
        assert d.views and all("sensor link dropped" in v.message for v in d.views)


def test_a_detector_without_detect_all_gives_its_one_droplet_per_view(cam):
    """The single-droplet protocol: ``ok`` as a one-element list, ``none`` as an empty one."""

    class One:
        def detect(self, image, views, polarity):
            return [ViewResult(views[0].name, DetectStatus.OK, 10.0, 20.0),
                    ViewResult(views[1].name, DetectStatus.NONE)]

    per_view = detect_all_views(One(), np.zeros((4, 4), np.uint8), cam.views, Polarity.DARK)
    assert [[r.status for r in rs] for rs in per_view] == [[DetectStatus.OK], []]


def test_two_droplets_tracing_to_one_nozzle_are_reported_not_resolved():
    """Attribution: two droplets within the radius of one nozzle are a conflict; a droplet
    reaching no nozzle is unreached; traced along a tilted flight, the tilt is undone."""
    nozzles = np.array([[0.0, 0.0, 0.0], [150.0, 0.0, 0.0]])
    a = attribute([[5.0, 0.0, -500.0], [-8.0, 3.0, -500.0], [75.0, 80.0, -500.0]], nozzles,
                  radius_um=50.0)
    assert a.conflicts == ((0, (0, 1)),) and a.unreached == (2,)
    assert a.claimed_once(0) is None and a.claimed_once(1) is None
    tilt = np.array([math.tan(math.radians(1.5)), 0.0, -1.0])
    b = attribute([150.0, 0.0, 0.0] + 500.0 * tilt, nozzles, radius_um=5.0, direction=tilt)
    assert list(b.nozzle) == [1] and b.distance_um[0] < 1e-9


def test_droplets_merged_in_one_view_are_ambiguous_with_one_line_naming_them(cam, detector):
    """Two nozzles 400 µm apart in X but 30 µm in Y: their droplets merge into one blob in the
    mirror view (``several``), so neither is located; one line names both nozzles and the
    blob."""
    from dropwatch.nozzles import HeadLayout, NozzleRow

    pitch, angle = math.hypot(400.0, 30.0), math.degrees(math.atan2(30.0, 400.0))
    layout = HeadLayout([NozzleRow("A", 2, pitch, angle, (-200.0, -15.0, 0.0))])
    out = run(cam, detector, layout, layout.positions_um(REFERENCE_UM) + FLIGHT_UM)
    assert [d.status for d in out.droplets] == [DropletStatus.AMBIGUOUS] * 2
    assert all(any(v.status is DetectStatus.SEVERAL for v in d.views) for d in out.droplets)
    assert len(out.ambiguities) == 1 and out.ambiguities[0].startswith("A1, A2: ")
    assert "merged" in out.ambiguities[0] and "mirror" in out.ambiguities[0]


def test_a_droplet_seen_in_one_view_only_is_undetected_not_missing(cam, detector):
    """A2's droplet flies out of the mirror view (Y beyond its edge) but is in the real view:
    its nozzle's droplet is ``undetected`` with the real view's result, not ``missing``; A1 is
    located as usual (the nozzles' reach set to a misdirection's, 60 µm: these two nozzles
    are 540 µm apart, a pitch no head has)."""
    from dropwatch.nozzles import HeadLayout, NozzleRow

    layout = HeadLayout([NozzleRow("A", 2, math.hypot(200.0, 500.0),
                                   math.degrees(math.atan2(500.0, 200.0)),
                                   (-100.0, 0.0, 0.0))])
    out = run(cam, detector, layout, layout.positions_um(REFERENCE_UM) + FLIGHT_UM,
              radius_um=60.0)
    a1, a2 = out.droplets
    assert a1.status is DropletStatus.OK
    assert a2.status is DropletStatus.UNDETECTED
    assert [v.view for v in a2.views] == ["real"] and a2.views[0].ok
