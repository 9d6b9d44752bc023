"""The shape steps the paper family leans on for real frames (dropwatch_plugins.detectors.shapes):
each on masks drawn with OpenCV, where the right answer is known."""

import cv2
import numpy as np
import pytest

from dropwatch_plugins.detectors import shapes


def canvas(h=200, w=200):
    return np.zeros((h, w), np.uint8)


def test_the_lensing_spot_is_filled_into_the_droplet_but_a_bay_open_to_the_border_is_not():
    ring = cv2.circle(canvas(), (100, 100), 30, 1, -1)
    cv2.circle(ring, (100, 100), 8, 0, -1)  # the spot: a hole
    cv2.rectangle(ring, (0, 0), (199, 20), 1, -1)  # a band along the top ...
    cv2.rectangle(ring, (90, 0), (110, 10), 0, -1)  # ... with a notch open to the border
    filled = shapes.fill_holes(ring.astype(bool))
    assert filled[100, 100] and filled.sum() == ring.sum() + (ring[92:109, 92:109] == 0).sum()
    assert not filled[5, 100]


def test_a_droplet_is_cut_off_its_ligament_and_its_touching_satellite():
    m = cv2.circle(canvas(), (100, 120), 30, 1, -1)
    cv2.rectangle(m, (96, 0), (104, 120), 1, -1)  # a ligament half-width 4: 0.13 of the radius
    cv2.circle(m, (140, 140), 10, 1, -1)  # a satellite touching it
    head = shapes.droplet_head(m.astype(bool), 6, 60)
    ys, xs = np.nonzero(head)
    assert abs(xs.mean() - 100) < 0.3 and abs(ys.mean() - 120) < 0.3
    alone = cv2.circle(canvas(), (100, 120), 30, 1, -1).astype(bool)
    assert (head ^ alone).sum() < 0.03 * alone.sum()  # the droplet's own pixels, but a rim


def test_a_droplet_merged_into_something_as_wide_is_not_cut_apart():
    m = cv2.circle(canvas(), (100, 120), 30, 1, -1)
    cv2.rectangle(m, (80, 0), (120, 120), 1, -1)  # a neck of 0.67 of its radius
    assert shapes.droplet_head(m.astype(bool), 6, 60) is None


def test_from_the_top_the_plate_is_never_the_droplet_but_one_hanging_by_a_ligament_is():
    plate = cv2.rectangle(canvas(), (0, 0), (199, 60), 1, -1)
    assert shapes.droplet_head(plate.astype(bool), 6, 60, from_top=True) is None
    hung = plate.copy()
    cv2.rectangle(hung, (98, 60), (102, 130), 1, -1)  # ligament half-width 2
    cv2.circle(hung, (100, 155), 25, 1, -1)
    head = shapes.droplet_head(hung.astype(bool), 6, 60, from_top=True)
    ys, xs = np.nonzero(head)
    assert abs(xs.mean() - 100) < 0.3 and abs(ys.mean() - 155) < 0.5
    thick = plate.copy()  # the droplet straight on a tip as wide as a third of it: no head
    cv2.rectangle(thick, (90, 60), (110, 130), 1, -1)
    cv2.circle(thick, (100, 140), 25, 1, -1)
    assert shapes.droplet_head(thick.astype(bool), 6, 60, from_top=True) is None


def test_a_droplet_leaving_the_view_is_a_cut_disk_and_a_vignetted_corner_is_not():
    inside = np.zeros((200, 200), bool)
    inside[1:-1, 1:-1] = True
    half = cv2.circle(canvas(), (199, 100), 30, 1, -1).astype(bool)
    assert shapes.cut_disk(half, inside, 6, 60)
    corner = np.zeros((200, 200), bool)
    yy, xx = np.mgrid[:200, :200]
    corner[(xx + yy > 330) & ((xx * 7 + yy * 3) % 11 > 2)] = True  # a ragged diagonal wedge
    assert not shapes.cut_disk(corner, inside, 6, 60)


@pytest.mark.parametrize("radius", [3, 8, 15])
def test_opening_by_a_disk_is_the_union_of_the_disks_that_fit(radius):
    rng = np.random.default_rng(radius)
    m = canvas()
    for _ in range(12):
        x, y, r = rng.integers(20, 180), rng.integers(20, 180), rng.integers(2, 30)
        cv2.circle(m, (int(x), int(y)), int(r), 1, -1)
    ours = shapes.open_by_disk(m.astype(bool), radius)
    yy, xx = np.mgrid[-radius:radius + 1, -radius:radius + 1]
    kernel = (xx**2 + yy**2 <= radius**2).astype(np.uint8)  # the Euclidean disk
    theirs = cv2.morphologyEx(m, cv2.MORPH_OPEN, kernel).astype(bool)
    assert (ours ^ theirs).sum() <= 0.01 * max(theirs.sum(), 1)


def test_the_circle_through_points_is_found_exactly():
    t = np.linspace(0, 2 * np.pi, 50)
    cx, cy, r = shapes.fit_circle(10.3 + 7.5 * np.cos(t), -4.2 + 7.5 * np.sin(t))
    assert (cx, cy, r) == pytest.approx((10.3, -4.2, 7.5), abs=1e-9)
    assert shapes.fit_circle(np.array([0.0, 1.0]), np.array([0.0, 1.0])) is None


def test_only_a_region_with_a_neck_above_something_droplet_wide_may_hold_a_hanging_droplet():
    tip = np.zeros((120, 80), bool)
    for y in range(120):  # a capillary narrowing to its tip
        half = 30 - y // 5
        tip[y, 40 - half:40 + half] = True
    assert not shapes.may_hang(tip, 6)
    hung = cv2.rectangle(canvas(), (0, 0), (199, 60), 1, -1)
    cv2.rectangle(hung, (98, 60), (102, 130), 1, -1)
    cv2.circle(hung, (100, 155), 25, 1, -1)
    assert shapes.may_hang(hung.astype(bool), 6)
