"""The detectors section: every installed detector on the same frames, against the bound."""

import numpy as np
import pytest

from dropwatch.evaluation import detectors


@pytest.fixture(scope="module")
def section(sim_ctx):
    return detectors.run(sim_ctx)


def test_every_detector_is_measured_on_the_same_frames_against_the_bound(sim_ctx, section):
    fig = section.figures
    assert set(fig["detectors"]) == set(sim_ctx.registry.names("detector"))
    crlb = np.array(fig["crlb_sigma_um"])
    assert np.all(crlb > 0) and np.all(crlb < 0.1)
    paper = fig["detectors"]["paper"]
    assert paper["located"] == fig["frames"]
    # A subpixel detector cannot beat the bound by more than the scatter of a 15-frame estimate.
    assert np.all(np.array(paper["sigma_over_crlb"]) > 0.5)
    assert np.allclose(paper["sigma_over_crlb"], np.array(paper["sigma_um"]) / crlb)
    # Hough snaps to the pixel grid: biased by far more than the subpixel detectors.
    bias = {n: max(np.hypot(*e["bias_px"][v]) for v in ("real", "mirror"))
            for n, e in fig["detectors"].items()}
    assert bias["hough"] > 5 * bias["paper"]
    assert section.plots["repeatability"].axes


def test_each_detector_is_calibrated_and_measured_on_the_same_grid(sim_ctx, section):
    acc = section.figures["accuracy_vs_droplet"]
    assert set(acc) == set(sim_ctx.registry.names("detector"))
    mean = {name: s["mean_3d_um"] for name, s in acc.items()}
    # The model fit is the most accurate, the pixel-snapping Hough circle by far the least.
    assert mean["fit"] == min(mean.values()) and mean["fit"] < mean["paper"]
    assert mean["hough"] > 5 * mean["paper"]
    table = section.tables[-1]
    assert [r[0] for r in table.rows] == list(acc) and "same" in table.title


def test_weighting_the_views_by_their_precision_brings_z_toward_the_bound(section):
    paper = section.figures["detectors"]["paper"]
    weighted = paper["weighted_triangulation"]
    direct, mirror = weighted["view_sigma_px"]
    assert mirror > direct  # the blurred mirror view is the noisier one
    assert weighted["sigma_um"][2] < paper["sigma_um"][2]
