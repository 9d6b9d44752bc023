"""The loop's per-droplet size (issue 16): on the simulated rig the moments give every droplet's
volume beside the blur-aware fit's, with the fit run on the first droplet and once in
``refit_every``; a droplet the moments cannot measure says why and the next one is fitted
again; the standard error is the scatter between droplets."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from dropwatch.config import load_config
from dropwatch.monitor.calibration_procedure import calibrate_rig, visit
from dropwatch.sizing import droplet_sizer
from dropwatch.sizing.droplet_sizer import DropletSizer
from dropwatch.sizing.fitted_size import droplet_size
from dropwatch.monitor.rig import build_rig
from dropwatch.plugin_host import build_registry, make_plugin_manager

CONFIGS = Path(__file__).resolve().parents[3] / "configs"


def calibrated_shots(config_path):
    """A simulated rig, calibrated as ``dropwatch run`` does, parked at the monitor position,
    and 24 frames (both delays) with their detections and positions."""
    registry = build_registry(make_plugin_manager())
    config = load_config(config_path, registry)
    rig = build_rig(config, registry)
    try:
        cal = calibrate_rig(rig, config)
        core = config.core
        visit(rig, core.monitor.stage_um or core.calibration.centre_um,
              core.calibration.approach_um, core.calibration.settle_timeout_s)
        m = core.monitor
        pair = cal.pair()
        shots = []
        for _ in range(12):
            for delay_us in m.delays_us:
                rig.strobe.set_timing(delay_us, m.pulse_width_us)
                getattr(rig.strobe, m.trigger)()
                frame = rig.camera.grab(m.grab_timeout_s)
                results = rig.detector.detect(frame.image, rig.views, rig.polarity)
                by = {r.view: r for r in results}
                xyz = pair.triangulate_one(by["real"].u_px, by["real"].v_px,
                                           by["mirror"].u_px, by["mirror"].v_px)[:3]
                shots.append((frame, results, xyz))
        yield rig, cal, shots
    finally:
        rig.close()


@pytest.fixture(scope="module")
def sim():
    """The embedded simulated rig (a dark droplet on a backlight)."""
    yield from calibrated_shots(None)


@pytest.fixture(scope="module")
def frontlit():
    """The front-lit rig: a bright droplet on a dark ground."""
    yield from calibrated_shots(CONFIGS / "sim-frontlit.yaml")


def true_volume_pl(frame) -> float:
    return frame.truth["volume_pl"]


def test_every_droplet_is_sized_and_the_moments_agree_with_the_fit(sim):
    rig, cal, shots = sim
    sizer = DropletSizer(rig.polarity, cal)
    sizes = [sizer.size(f.image, rig.views, res, xyz) for f, res, xyz in shots]
    assert all(s.ok for s in sizes), [s.why for s in sizes if not s.ok]
    # the first droplet of each cell of the field is fitted (each delay's, 120 px apart; one
    # sitting on a cell's edge may make two), every other sized from its moments
    fitted = [i for i, s in enumerate(sizes) if s.method == "two_views"]
    assert fitted[:2] == [0, 1] and len(fitted) == len(sizer._cells) <= 4
    rest = [i for i in range(len(shots)) if i not in fitted]
    assert {sizes[i].method for i in rest} == {"two_views_moments"}
    fit = [droplet_size(shots[i][0].image, rig.views, shots[i][1], rig.polarity, cal,
                        shots[i][2]).volume_pl for i in rest]
    moments = np.array([sizes[i].volume_pl for i in rest])
    # the same droplets: the two methods' means within 0.3 % and each droplet within 1 %
    assert moments.mean() == pytest.approx(np.mean(fit), rel=3e-3)
    assert np.max(np.abs(moments / np.array(fit) - 1.0)) < 0.01
    truth = np.array([true_volume_pl(shots[i][0]) for i in rest])
    assert np.mean(np.abs(moments / truth - 1.0)) < 0.006
    # the equivalent sphere's diameter is the volume's
    s = sizes[rest[3]]
    assert s.diameter_um == pytest.approx((6.0 * s.volume_pl * 1000.0 / math.pi) ** (1 / 3))


def test_the_standard_error_is_the_scatter_between_droplets(sim):
    rig, cal, shots = sim
    sizer = DropletSizer(rig.polarity, cal)
    sizes = [sizer.size(f.image, rig.views, res, xyz) for f, res, xyz in shots]
    for delay in (0, 1):  # each delay's droplets are one population (they differ in place)
        mine = [s for s in sizes[delay::2] if s.method == "two_views_moments"]
        vols = np.array([s.volume_pl for s in mine])
        se = np.median([s.volume_se_pl for s in mine])
        # the SE is an upper bound (the second moments' correlation is left out) within 2.5×
        assert 0.8 * vols.std(ddof=1) <= se <= 2.5 * vols.std(ddof=1)


def test_the_fit_runs_once_in_refit_every(sim):
    rig, cal, shots = sim
    sizer = DropletSizer(rig.polarity, cal, refit_every=5)
    fitted, cells = [], 0
    for i, (f, res, xyz) in enumerate(shots):
        if sizer.size(f.image, rig.views, res, xyz).method == "two_views":
            if len(sizer._cells) > cells:  # a cell's first droplet
                cells = len(sizer._cells)
            else:
                fitted.append(i)
    # besides each cell's first droplet, one in six (five sized between)
    assert len(fitted) >= 2 and set(np.diff(fitted)) == {6}


def test_a_droplet_at_the_views_edge_says_why_and_the_next_is_fitted_again(sim):
    rig, cal, shots = sim
    sizer = DropletSizer(rig.polarity, cal)
    frame, results, xyz = shots[0]
    assert sizer.size(frame.image, rig.views, results, xyz).ok
    # the real view narrowed so that its right edge is 5 px from the droplet
    real = next(r for r in results if r.view == "real")
    narrow = tuple(dataclasses.replace(v, w_px=int(real.u_px) + 5 - v.x_px)
                   if v.name == "real" else v for v in rig.views)
    cut = sizer.size(frame.image, narrow, results, xyz)
    assert not cut.ok and "crosses the view's edge" in cut.why and math.isnan(cut.volume_pl)
    again = sizer.size(frame.image, rig.views, results, xyz)
    assert again.ok and again.method == "two_views"


def test_a_frame_without_both_centroids_is_not_sized(sim):
    rig, cal, shots = sim
    sizer = DropletSizer(rig.polarity, cal)
    frame, results, xyz = shots[0]
    sizer.size(frame.image, rig.views, results, xyz)
    got = sizer.size(frame.image, rig.views, results[:1], xyz)
    assert not got.ok and "no centroid" in got.why


def test_refit_every_must_be_a_whole_number():
    with pytest.raises(ValueError, match="refit_every must be a whole number >= 1"):
        DropletSizer("dark", None, refit_every=0)


def test_a_bright_droplet_is_fitted_once_per_cell_of_the_field_and_sized_there(frontlit):
    # A lit droplet's step follows the light on it (the vignetting), which its dark ground
    # does not show: each delay's droplet (120 px apart) gets a fit of its own, once.
    rig, cal, shots = frontlit
    sizer = DropletSizer(rig.polarity, cal)
    sizes = [sizer.size(f.image, rig.views, res, xyz) for f, res, xyz in shots]
    fitted = [i for i, s in enumerate(sizes) if s.method == "two_views"]
    assert fitted[:2] == [0, 1] and len(fitted) == len(sizer._cells) <= 4
    rest = [i for i in range(len(shots)) if i not in fitted]
    assert {sizes[i].method for i in rest} == {"two_views_moments"}
    vols = np.array([sizes[i].volume_pl for i in rest])
    truth = np.array([true_volume_pl(shots[i][0]) for i in rest])
    assert np.mean(np.abs(vols / truth - 1.0)) < 0.006


def test_one_view_alone_is_sized_as_a_solid_of_revolution_and_says_so(sim):
    # A single-view dataset: the direct view only, the position known from elsewhere
    rig, cal, shots = sim
    frame, results, xyz = shots[3]
    real_only = [r for r in results if r.view == "real"]
    one = droplet_size(frame.image, rig.views, real_only, rig.polarity, cal, xyz)
    both = droplet_size(frame.image, rig.views, results, rig.polarity, cal, xyz)
    assert one.ok and one.method == "revolution" and both.method == "two_views"
    assert set(one.silhouettes) == {"real"}
    assert one.volume_pl == pytest.approx(true_volume_pl(frame), rel=0.02)
    assert one.volume_se_pl > 0


def test_a_refit_moves_the_volume_by_an_eighth_of_what_it_would_alone(sim, monkeypatch):
    # A nozzle's volume chart sees subgroup means to ~0.03 %: a refit (once in refit_every)
    # must not jump every later volume by a fit's own error; it moves the step an eighth.
    rig, cal, shots = sim
    probe = shots[3]  # a droplet of the cell the refits land in

    def jumps(share):
        monkeypatch.setattr(droplet_sizer, "REFIT_SHARE", share)
        sizer = DropletSizer(rig.polarity, cal, refit_every=3)
        out, last = [], None
        for f, res, xyz in shots:
            if sizer.size(f.image, rig.views, res, xyz).method == "two_views" and last:
                now = sizer.size(probe[0].image, rig.views, probe[1], probe[2]).volume_pl
                out.append(abs(now / last - 1.0))
            if sizer._cells and len(sizer._cells) == 2:
                sizer._since_fit -= 1  # the probe is not a droplet of the run
                last = sizer.size(probe[0].image, rig.views, probe[1], probe[2]).volume_pl
        return np.array(out)

    share = droplet_sizer.REFIT_SHARE
    alone, blended = jumps(1.0), jumps(share)
    assert len(alone) >= 4 and alone.max() > 1e-3  # one fit's own error moves the volume
    assert blended.max() <= 0.2 * alone.max()


def test_a_droplet_with_satellites_beside_it_is_left_unsized_not_sized_with_them(sim):
    rig, cal, shots = sim
    sizer = DropletSizer(rig.polarity, cal)
    frame, results, xyz = shots[0]
    assert sizer.size(frame.image, rig.views, results, xyz).ok
    seen = [dataclasses.replace(r, satellites=1) if r.view == "mirror" else r for r in results]
    got = sizer.size(frame.image, rig.views, seen, xyz)
    assert not got.ok and "satellites beside the droplet" in got.why
    assert math.isnan(got.volume_pl)
