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
    in_view = [s for s in truth.satellites_px if case.views()[0].y_px <= s[1]]
    assert res.satellites >= len(in_view), res
