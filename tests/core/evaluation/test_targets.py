"""The targets section: the paper's method and dropwatch's on the same frames of the simulated
rig with its error sources on (quick mode)."""

import numpy as np
import pytest

from dropwatch.evaluation import targets
from dropwatch.evaluation.methods import DROPWATCH, PAPER, method_config


@pytest.fixture(scope="module")
def section(realistic_ctx):
    return targets.run(realistic_ctx)


def test_each_method_is_measured_with_its_own_detector_and_calibration(realistic_ctx):
    paper = method_config(realistic_ctx, PAPER)
    ours = method_config(realistic_ctx, DROPWATCH)
    assert paper.plugins["detector"].type == "paper" and paper.core.calibration.model == "dlt"
    assert not paper.core.calibration.weight_views
    assert ours.plugins["detector"].type == "fit" and ours.core.calibration.model == "mirror"
    assert ours.core.calibration.radial_terms == 1
    rest = targets.at_rest(realistic_ctx, DROPWATCH)
    assert rest.raw["strobe"]["position_jitter_um"] == 0.0


def test_dropwatch_meets_its_targets_and_beats_the_paper_method(section):
    f = section.figures
    ours, paper = f["methods"]["dropwatch"], f["methods"]["paper"]
    assert f["met"] == {"repeatability": True, "accuracy_floor": True,
                        "never_worse_than_paper": True}
    assert max(ours["repeatability"]["sigma_over_crlb"]) <= targets.REPEATABILITY_TARGET
    assert ours["mean_3d_over_floor"] <= targets.ACCURACY_TARGET
    assert ours["vs_droplet"]["mean_3d_um"] < paper["vs_droplet"]["mean_3d_um"]
    # The Cramér–Rao bound is a bound: no unbiased method beats it by more than the scatter of
    # a 15-frame estimate of σ.
    for m in (ours, paper):
        assert min(m["repeatability"]["sigma_over_crlb"]) > 0.6
        assert np.isfinite(m["floor_vs_droplet"]["mean_3d_um"])


def test_the_targets_table_says_what_was_required_and_whether_it_was_met(section):
    table = {t.title: t for t in section.tables}["Targets"]
    assert [r[1] for r in table.rows] == ["≤ 1.5", "≤ 1.5", "≤ 1.1", "≤ 1.1", "≤ 1"]
    assert all(isinstance(r[3], bool) for r in table.rows)
    assert "repeatability" in section.plots
