"""Tracking mode: windows around the last droplet per delay, the fall-back to the whole views,
and the loop using them on the simulated rig."""

import numpy as np
import pytest

from dropwatch.config import load_config, parse_config
from dropwatch.monitor.calibration_procedure import calibrate_rig, visit
from dropwatch.monitor.loop import Monitor
from dropwatch.monitor.rig import build_rig
from dropwatch.monitor.tracking import Search, Tracker, window_views
from dropwatch.plugin_host import build_registry, make_plugin_manager
from dropwatch.types import DetectStatus, ViewRect, ViewResult

VIEWS = (ViewRect("real", 0, 0, 320, 480), ViewRect("mirror", 320, 0, 320, 480))


def test_windows_are_centred_on_the_last_centroid_and_kept_inside_the_view():
    w = window_views({"real": (100.4, 200.6), "mirror": (635.0, 2.0)}, VIEWS, 48)
    assert w[0] == ViewRect("real", 76, 177, 48, 48)  # centred (rounded)
    assert w[1] == ViewRect("mirror", 592, 0, 48, 48)  # pushed back inside the mirror view
    assert window_views({}, VIEWS, 48) == VIEWS  # no centroid: the whole view
    assert window_views({"real": (5.0, 5.0)}, (ViewRect("real", 0, 0, 30, 20),), 48) == (
        ViewRect("real", 0, 0, 30, 20),)  # a view smaller than the window is used whole


def test_a_track_per_delay_starts_on_a_full_find_and_ends_on_a_miss():
    t = Tracker(40)
    assert t.windows(400.0, VIEWS) is None
    ok = [ViewResult("real", DetectStatus.OK, 100.0, 200.0),
          ViewResult("mirror", DetectStatus.OK, 480.0, 210.0)]
    t.update(400.0, ok)
    assert [v.name for v in t.windows(400.0, VIEWS)] == ["real", "mirror"]
    assert t.windows(700.0, VIEWS) is None  # another delay: its own track
    assert not t.update(400.0, [ok[0], ViewResult("mirror", DetectStatus.EDGE, 470.0, 200.0)])
    assert t.windows(400.0, VIEWS) is None


def test_the_same_windows_are_handed_out_until_a_centroid_moves_a_pixel():
    """A detector may key its cached window geometry on the windows object, so the tracker
    keeps it while the droplets stay on their pixels, and makes new ones when one moves."""
    t = Tracker(40)

    def found(u_real):
        return [ViewResult("real", DetectStatus.OK, u_real, 200.0),
                ViewResult("mirror", DetectStatus.OK, 480.0, 210.0)]

    assert t.update(400.0, found(100.1))
    first = t.windows(400.0, VIEWS)
    assert t.update(400.0, found(99.8))  # the same pixel (rounded): the same windows
    assert t.windows(400.0, VIEWS) is first
    assert t.update(400.0, found(101.2))  # a pixel on: new windows, centred on it
    moved = t.windows(400.0, VIEWS)
    assert moved is not first and moved[0] == ViewRect("real", 81, 180, 40, 40)
    assert t.windows(400.0, tuple(VIEWS)[::-1]) is not moved  # other views: made for them


@pytest.fixture(scope="module")
def sim():
    registry = build_registry(make_plugin_manager())
    base = load_config(None, registry)
    rig = build_rig(base, registry)
    cal = calibrate_rig(rig, base)
    rig.close()
    return registry, base, cal


def run_cycles(sim, window_px, n, between=lambda cycle, rig: None):
    registry, base, cal = sim
    raw = dict(base.raw, monitor=dict(base.raw["monitor"], tracking_window_px=window_px))
    config = parse_config(raw, registry, "tracking.yaml")
    rig = build_rig(config, registry)
    try:
        visit(rig, config.core.calibration.centre_um, 20.0, 1.0)
        monitor = Monitor(rig, cal, config.core.monitor, None, None)
        records = []
        for i in range(n):
            between(i, rig)
            records.append(monitor.cycle(i))
    finally:
        rig.close()
    return [d for r in records for d in r.droplets]


def test_after_the_first_find_each_droplet_is_found_in_its_window_at_the_same_place(sim):
    tracked = run_cycles(sim, 48, 6)
    full = run_cycles(sim, 0, 6)  # same seed: the same droplets and noise
    assert [d.search for d in tracked] == ["full"] * 2 + ["window"] * 10
    assert {d.search for d in full} == {"full"}
    for t, f in zip(tracked, full):
        assert t.status.value == f.status.value == "ok"
        # The detector sees a smaller background around the droplet: the same place to within
        # a fraction of the 0.25 µm droplet jitter.
        assert np.linalg.norm(t.position_um - f.position_um) < 0.05
        win = {v.view: v for v in t.views}
        assert all(abs(win[v].u_px - fv.u_px) < 0.05 for v, fv in
                   ((fv.view, fv) for fv in f.views))


def test_a_droplet_that_leaves_its_window_is_found_in_the_whole_views_and_said_so(sim):
    def jump(cycle, rig):
        if cycle == 3:  # the nozzle moves 60 µm (24 px) along X: out of a 48 px window
            x, y, z = rig.stage.position_um()
            rig.stage.move_to(x + 60.0, y, z)
            rig.stage.wait_settled(1.0)

    droplets = run_cycles(sim, 48, 5, jump)
    searches = [d.search for d in droplets]
    assert searches[:6] == ["full", "full", "window", "window", "window", "window"]
    assert searches[6:8] == [Search.MISSED.value] * 2 and searches[8:] == ["window"] * 2
    assert all(d.status.value == "ok" for d in droplets)
    moved = droplets[6].x_um - droplets[4].x_um
    assert moved == pytest.approx(60.0, abs=1.0)
