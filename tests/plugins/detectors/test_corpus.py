"""Every detector on the corpus of real-looking shadowgraphs (dropwatch_plugins.sim.shadowgraph_
corpus): the main droplet ``ok`` within the corpus's tolerance wherever it can be measured, never
``ok`` where it cannot, and the satellites counted."""

import numpy as np
import pytest

from dropwatch.api import DetectStatus, Polarity
from dropwatch_plugins.sim.shadowgraph_corpus import CASES, tolerance_px

HELD = ["paper", "weighted", "fit", "fast", "hough"]


@pytest.fixture(scope="module")
def frames():
    return {case.name: case.render(seed=7) for case in CASES}


@pytest.mark.parametrize("name", HELD)
@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_the_main_droplet_and_nothing_else_is_ok(registry, frames, name, case):
    reg = registry.get("detector", name)
    image, truth = frames[case.name]
    (res,) = reg.factory(reg.settings(), case.context()).detect(image, case.views(),
                                                                Polarity.DARK)
    if not case.expect_ok:
        assert res.status is not DetectStatus.OK, res
        return
    assert res.ok, res.message
    err = float(np.hypot(res.u_px - truth.centre_px[0], res.v_px - truth.centre_px[1]))
    assert err <= tolerance_px(name), (err, res)
    assert abs(res.diameter_px - truth.diameter_px) < 0.05 * truth.diameter_px + 2, res
    top = case.views()[0].y_px  # satellites trail above the droplet: the view's top cuts them
    inside = [s for s in truth.satellites_px if s[1] - s[2] / 2 > top + 2]
    cut = [s for s in truth.satellites_px if abs(s[1] - top) <= s[2] / 2 + 2]
    assert len(inside) <= res.satellites <= len(inside) + len(cut), (res, truth)


LARGE = [c for c in CASES if c.scene.width_px > 1024]


@pytest.mark.parametrize("name", ["paper", "fit"])
@pytest.mark.parametrize("case", LARGE, ids=[c.name for c in LARGE])
def test_a_large_view_searched_coarse_to_fine_is_measured_as_at_full_resolution(
        registry, frames, name, case):
    """A view over coarse_search_above_px is searched reduced first: the droplet it finds is
    measured at full resolution, to what the whole view at full resolution gives."""
    reg = registry.get("detector", name)
    image, truth = frames[case.name]
    coarse, = reg.factory(reg.settings(), case.context()).detect(image, case.views(),
                                                                  Polarity.DARK)
    whole = reg.settings().model_copy(update={"coarse_search_above_px": 0})
    full, = reg.factory(whole, case.context()).detect(image, case.views(), Polarity.DARK)
    assert coarse.ok and full.ok, (coarse, full)
    assert abs(coarse.u_px - full.u_px) < 0.02 and abs(coarse.v_px - full.v_px) < 0.02
    assert coarse.satellites >= full.satellites - 1
