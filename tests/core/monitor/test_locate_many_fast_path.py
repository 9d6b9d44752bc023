"""locate_all's per-frame shortcuts give what the plain steps give: the nozzle prior made once
per (layout, reference, firing pattern) and reused, the attribution read from the
correspondence's own trace back to the plate, the pairing with each lens undone once per
droplet. From exact centres (no rendering): each case is a few milliseconds."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.head_frames import HeadCamera, diagonal_head
from dropwatch.geometry import compiled_triangulation
from dropwatch.geometry.correspondence import NozzlePrior, correspond
from dropwatch.head.attribution import attribute
from dropwatch.monitor import locate_many
from dropwatch.monitor.locate_many import locate_all
from dropwatch.plugin_host import build_registry, make_plugin_manager
from dropwatch.types import DetectStatus, DropletStatus, Frame, ViewResult

FLIGHT_UM = np.array([0.0, 0.0, -550.0])
FRAME = Frame(image=None, index=1, t_s=0.0, delay_us=550.0)


@pytest.fixture(scope="module")
def cam():
    return HeadCamera(build_registry(make_plugin_manager()))


def exact_views(cam, drops_um, order=None):
    """The two views' results of droplets at ``drops_um``, at their exact centres (the mirror
    view's list in ``order``)."""
    real, mirror = cam.rig.image_px("real", drops_um), cam.rig.image_px("mirror", drops_um)
    if order is not None:
        mirror = mirror[order]
    return [[ViewResult("real", DetectStatus.OK, float(u), float(v), 20.0) for u, v in real],
            [ViewResult("mirror", DetectStatus.OK, float(u), float(v), 20.0)
             for u, v in mirror]]


def test_the_correspondence_with_a_prior_made_before_pairs_as_without_it(cam):
    layout = diagonal_head(1, 6, 150.0)
    nozzles = layout.positions_um((0.0, 0.0, 0.0))
    drops = nozzles + FLIGHT_UM
    order = np.random.default_rng(3).permutation(len(drops))
    real, mirror = cam.rig.image_px("real", drops), cam.rig.image_px("mirror", drops)[order]
    plain = correspond(cam.pair, real, mirror, nozzles, prior_radius_um=60.0)
    made = correspond(cam.pair, real, mirror, None, prior_radius_um=60.0,
                      prior=NozzlePrior(nozzles))
    assert len(plain.pairs) == len(drops) and plain.ambiguities == ()
    for a, b in ((plain.pairs, made.pairs), (plain.nozzle, made.nozzle),
                 (plain.position_um, made.position_um), (plain.residual_px, made.residual_px)):
        np.testing.assert_array_equal(a, b)


def test_the_correspondences_trace_is_the_attributions(cam):
    """Each pair's nozzle from the compiled pass equals attribute() on its position, strays
    (traced to no nozzle) included."""
    layout = diagonal_head(1, 6, 150.0)
    nozzles = layout.positions_um((0.0, 0.0, 0.0))
    drops = np.vstack([nozzles + FLIGHT_UM, [[300.0, -100.0, -380.0]]])
    real, mirror = cam.rig.image_px("real", drops), cam.rig.image_px("mirror", drops)
    corr = correspond(cam.pair, real, mirror, nozzles, prior_radius_um=60.0)
    att = attribute(corr.position_um, nozzles, radius_um=60.0)
    assert -1 in corr.nozzle.tolist()  # the stray
    np.testing.assert_array_equal(corr.nozzle, att.nozzle)


def test_a_moved_reference_gets_its_own_prior_and_the_droplets_their_nozzles(cam):
    """A survey steps the head: the same pattern at another reference is traced to the
    nozzles there (the prior is cached per reference, never reused for another)."""
    layout = diagonal_head(1, 5, 150.0)
    fired = layout.ids
    for shift in ((0.0, 0.0, 0.0), (60.0, -40.0, 0.0), (0.0, 0.0, 0.0)):
        drops = layout.positions_um(shift) + FLIGHT_UM
        out = locate_all(exact_views(cam, drops), cam.pair, layout, np.array(shift), fired,
                         cycle=0, frame=FRAME)
        assert [d.status for d in out.droplets] == [DropletStatus.OK] * 5, shift
        assert [d.nozzle for d in out.droplets] == list(fired)
        for d, truth in zip(out.droplets, drops):
            assert np.linalg.norm(d.position_um - truth) < 0.01
    prior = locate_many._prior(layout, (60.0, -40.0, 0.0), tuple(fired))
    assert prior is locate_many._prior(layout, np.array([60.0, -40.0, 0.0]), tuple(fired))
    np.testing.assert_allclose(prior.nozzles_um, layout.positions_um((60.0, -40.0, 0.0)))


def test_triangulating_ideal_pixels_is_triangulating_the_observed_ones():
    """Lenses undone once per droplet then triangulate_ideal: the same numbers as
    triangulate_one undoing them per call, on a pair with distortion in both views."""
    rng = np.random.default_rng(5)
    P = np.hstack([np.eye(3), [[0.0], [0.0], [1000.0]]])
    Q = np.hstack([[[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]], [[0.0], [0.0],
                                                                          [1000.0]]])
    thirds = np.stack([P[2], P[2], Q[2], Q[2]])
    rows = np.stack([P[0], P[1], Q[0], Q[1]])
    k = compiled_triangulation.pack(thirds, rows, P, Q, (1e-3, -2e-4, 0.1, -0.2, 1.0),
                                    (-5e-4, 1e-4, 0.0, 0.3, 1.0))
    for u, v, s, t in rng.uniform(-0.5, 0.5, (20, 4)):
        ua, va = compiled_triangulation._ideal(k, compiled_triangulation._LENS_REAL, u, v)
        ub, vb = compiled_triangulation._ideal(k, compiled_triangulation._LENS_MIRROR, s, t)
        assert (compiled_triangulation.triangulate_ideal(k, ua, va, ub, vb)
                == compiled_triangulation.triangulate_one(k, u, v, s, t))
