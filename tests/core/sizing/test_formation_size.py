"""A droplet's size beside its satellites (issue 16): the silhouette refuses a window with a
satellite in it; sized again with the satellites painted over, the droplet measures as it does
alone. The simulator draws the same droplets and noise with and without satellites (separate
random streams), so the two sizes compare frame by frame: measured within 0.01 % of each
other, and within 0.22 % of the 60 µm truth (exact calibration)."""

from __future__ import annotations

import numpy as np
import pytest

from dropwatch.sizing.fitted_size import droplet_size
from dropwatch.sizing.formation_size import size_beside_satellites, without_other_blobs
from dropwatch.types import Polarity

from test_formation import VIEWS, shoot, sim_rig

DELAYS = (300.0, 450.0, 600.0, 800.0)


def sizes(probability):
    _, strobe, camera, cal = sim_rig(satellite_probability=probability, satellite_count=2)
    out = []
    for delay in DELAYS:
        frame, results = shoot(strobe, camera, delay)
        first = droplet_size(frame.image, VIEWS, results, Polarity.DARK, cal,
                             frame.truth["droplet_um"])
        again = size_beside_satellites(frame.image, VIEWS, results, Polarity.DARK, cal,
                                       frame.truth["droplet_um"], first)
        out.append((frame, results, first, again))
    return out


def test_a_droplet_with_satellites_in_its_window_is_sized_as_it_is_alone():
    alone, beside = sizes(0.0), sizes(1.0)
    for (_, _, plain, same), (_, _, refused, again) in zip(alone, beside):
        assert plain.ok and same is plain  # nothing in the way: the first size stands
        assert not refused.ok and "several" in refused.why
        assert again.ok, again.why
        assert again.diameter_um == pytest.approx(plain.diameter_um, rel=1e-3)
        assert again.diameter_um == pytest.approx(60.0, rel=0.003)


def test_painting_leaves_the_main_droplet_and_puts_the_ground_where_the_satellites_were():
    _, strobe, camera, cal = sim_rig(satellite_probability=1.0, satellite_count=2)
    frame, results = shoot(strobe, camera, 450.0)
    clean = without_other_blobs(frame.image, VIEWS, results, Polarity.DARK)
    assert clean.dtype == frame.image.dtype and clean.shape == frame.image.shape
    for view in ("real", "mirror"):
        u, v = (int(round(c)) for c in frame.truth["centres_px"][view])
        box = (slice(v - 3, v + 4), slice(u - 3, u + 4))
        assert np.array_equal(clean[box], frame.image[box])  # the droplet untouched
    for sat in frame.truth["satellites_um"]:
        for view, (u, v) in camera.centres_px(sat).items():
            u, v = int(round(u)), int(round(v))
            ground = np.median(frame.image[v - 20:v + 21, u + 25:u + 35])  # beside it
            assert frame.image[v, u] < ground - 30  # a dark satellite before (blurred: mirror)
            assert abs(int(clean[v, u]) - ground) < 6  # the ground after (noise σ ≈ 2)
