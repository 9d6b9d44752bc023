"""The ``fast`` detector's ``detect_all``: every droplet of each view of a head's frame (rendered
through the sim camera's renderer with a capillary at every nozzle), against the exact centres.
The accuracy bounds are the single-droplet tests' (test_fast.py: mean / max 0.015 / 0.04 px
direct, 0.025 / 0.06 px mirror)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from benchmarks.head_frames import HeadCamera, diagonal_head
from dropwatch.types import DetectStatus, Polarity
from dropwatch_plugins.detectors import fast_many
from dropwatch_plugins.detectors.fast import FastDetector

from .test_fast import MAX_PX, MEAN_PX

FLIGHT_UM = np.array([0.0, 0.0, -550.0])


@pytest.fixture(scope="module")
def cam(registry):
    return HeadCamera(registry)


@pytest.fixture(scope="module")
def detector(cam):
    return FastDetector(None, cam.context)


def matched(results, truth_px):
    """Each result's distance to the nearest true centre, and which centre that is."""
    uv = np.array([(r.u_px, r.v_px) for r in results]).reshape(-1, 2)
    d = np.hypot(uv[:, None, 0] - truth_px[None, :, 0], uv[:, None, 1] - truth_px[None, :, 1])
    return d.min(axis=1), d.argmin(axis=1)


@pytest.mark.parametrize("polarity", [Polarity.DARK, Polarity.BRIGHT], ids=lambda p: p.value)
def test_every_droplet_of_two_45_degree_rows_is_found_as_accurately_as_one(registry, polarity):
    """Two 45° rows of 5 at two heights (rows fired at two times), each droplet with a
    satellite trailing 80 µm above it, a capillary at every nozzle: each view reports exactly
    the 10 droplets, each ok, within the single droplet's bounds, backlit each with its own
    satellite (front-lit, the satellites far behind the mirror's focus are too faint for the
    decimated search, as for one droplet's); no nozzle tip is reported."""
    cam = HeadCamera(registry, polarity=polarity)
    det = FastDetector(None, cam.context)
    layout = diagonal_head(2, 5, 160.0, row_step_um=(-60.0, 60.0, 0.0))
    nozzles = layout.positions_um((0.0, 0.0, 0.0))
    height_um = np.where(np.arange(10) < 5, 150.0, -150.0)  # row A fired 150 µs before row B
    drops = nozzles + FLIGHT_UM + height_um[:, None] * (0.0, 0.0, 1.0)
    errors = {"real": [], "mirror": []}
    for seed in range(3):
        shot = cam.shoot(nozzles, drops, np.random.default_rng(seed),
                         satellites_um=drops + (0.0, 0.0, 80.0))
        per_view = det.detect_all(shot.image, cam.views, polarity)
        for view, results in zip(("real", "mirror"), per_view):
            assert len(results) == 10, [(r.status.value, r.message) for r in results]
            assert all(r.ok and r.view == view for r in results), results
            if polarity is Polarity.DARK:
                assert [r.satellites for r in results] == [1] * 10
            err, which = matched(results, shot.centres_px[view])
            assert sorted(which) == list(range(10))  # one result per droplet
            errors[view] += list(err)
            size = shot.diameter_px[view][which]
            assert np.all(np.abs([r.diameter_px for r in results] - size) < 1.5)
    for view, e in errors.items():
        assert np.mean(e) < MEAN_PX[view] and np.max(e) < MAX_PX[view], (view, np.mean(e),
                                                                          np.max(e))


def test_two_droplets_merged_in_one_view_are_one_several_result_never_a_centroid(cam,
                                                                                  detector):
    """Two droplets 30 µm apart in Y overlap in the mirror view: one ``several`` result there
    (with the merged blob's rough centre between them), none ``ok``; the real view, where they
    are 400 µm apart, reports both."""
    nozzles = np.array([[-200.0, 0.0, 0.0], [200.0, 30.0, 0.0]])
    shot = cam.shoot(nozzles, nozzles + FLIGHT_UM, np.random.default_rng(1))
    real, mirror = detector.detect_all(shot.image, cam.views, Polarity.DARK)
    assert [r.status for r in real] == [DetectStatus.OK, DetectStatus.OK]
    assert [r.status for r in mirror] == [DetectStatus.SEVERAL], mirror
    true_u = shot.centres_px["mirror"][:, 0]
    assert true_u.min() < mirror[0].u_px < true_u.max()
    assert "merged" in mirror[0].message


def test_a_droplet_cut_by_the_view_border_is_edge(cam, detector):
    """A droplet straddling the real view's right border (and the mirror view's left) is
    ``edge``, the others ok."""
    u_border_um = 400.0  # the real view's 320 px at 2.5 µm/px about the aim
    nozzles = np.array([[u_border_um - 5.0, 0.0, 0.0], [0.0, 150.0, 0.0]])
    shot = cam.shoot(nozzles, nozzles + FLIGHT_UM, np.random.default_rng(2))
    real, _ = detector.detect_all(shot.image, cam.views, Polarity.DARK)
    statuses = sorted(r.status.value for r in real)
    assert statuses == ["edge", "ok"], [(r.status.value, r.u_px, r.message) for r in real]


def test_an_empty_frame_and_a_bad_frame(cam, detector):
    """Nozzles but no droplet: empty lists (the tips are never droplets); a 3-D frame: one
    error result per view saying what was wrong."""
    nozzles = diagonal_head(1, 4, 160.0).positions_um((0.0, 0.0, 0.0))
    shot = cam.shoot(nozzles, np.empty((0, 3)), np.random.default_rng(3))
    assert detector.detect_all(shot.image, cam.views, Polarity.DARK) == [[], []]
    bad = detector.detect_all(np.zeros((4, 4, 3), np.uint8), cam.views, Polarity.DARK)
    assert [[r.status for r in rs] for rs in bad] == [[DetectStatus.ERROR]] * 2
    assert "2-D uint8 or uint16" in bad[0][0].message


def test_the_frame_halved_once_gives_what_each_view_halved_alone_gives(cam, detector):
    """detect_all halves the whole frame once when the views lie on the decimated grid (the
    rig's side-by-side views): every result is the one each view's own halving gives,
    field for field; a view off the grid (shifted 1 px) halves its own."""
    layout = diagonal_head(2, 5, 160.0, row_step_um=(-60.0, 60.0, 0.0))
    nozzles = layout.positions_um((0.0, 0.0, 0.0))
    height_um = np.where(np.arange(10) < 5, 150.0, -150.0)
    drops = nozzles + FLIGHT_UM + height_um[:, None] * (0.0, 0.0, 1.0)
    shot = cam.shoot(nozzles, drops, np.random.default_rng(4))
    assert detector._frame_halved(shot.image, cam.views) is not None
    once = detector.detect_all(shot.image, cam.views, Polarity.DARK)
    alone = [fast_many.measure_view(detector, shot.image, v, True, 1.0) for v in cam.views]
    assert [len(r) for r in once] == [10, 10]
    assert repr(once) == repr(alone)  # NaN fields too
    off = [dataclasses.replace(v, x_px=v.x_px + 1, w_px=v.w_px - 1) for v in cam.views]
    assert detector._frame_halved(shot.image, off) is None
