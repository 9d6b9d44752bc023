"""The error budget and the calibration models section, on the simulated rig with its error
sources on (quick mode)."""

import numpy as np
import pytest

from dropwatch.evaluation import budget, models
from dropwatch.evaluation.context import EvalContext


@pytest.fixture(scope="module")
def budget_section(realistic_ctx):
    return budget.run(realistic_ctx)


def test_budget_shares_add_up_to_the_total_and_name_the_dominant_source(budget_section):
    f = budget_section.figures
    shares = f["shares_um2"]
    assert list(shares) == [s for s, _, _ in budget.STEPS] + ["remaining"]
    assert sum(shares.values()) == pytest.approx(f["mean_square_3d_um2"], rel=1e-9)
    assert f["dominant"] == max(shares, key=shares.get)
    # With every source off, the exact centres through an exact calibration leave nothing.
    assert shares["remaining"] < 1e-6 * f["mean_square_3d_um2"]
    # The default calibration has a lens term: the 2 px lens distortion is a small part of it.
    assert shares["lens model"] < 0.1 * f["mean_square_3d_um2"]
    assert f"{f['dominant']} dominates" in budget_section.notes[0]


def test_without_a_lens_model_the_lens_share_is_large(realistic_ctx, budget_section):
    from dropwatch.config import parse_config
    from dropwatch.evaluation.context import deep_merge

    raw = deep_merge(realistic_ctx.config.raw, {"calibration": {"model": "dlt"}})
    ctx = EvalContext(parse_config(raw, realistic_ctx.registry, "dlt"),
                      realistic_ctx.registry, quick=True)
    dlt = budget.run(ctx).figures
    ours = budget_section.figures
    assert dlt["shares_um2"]["lens model"] > 0.2 * dlt["mean_square_3d_um2"]
    assert dlt["shares_um2"]["lens model"] > 5 * ours["shares_um2"]["lens model"]
    assert ours["mean_square_3d_um2"] < dlt["mean_square_3d_um2"]


def test_budget_needs_a_camera_whose_error_sources_can_be_switched_off(sim_registry, tmp_path):
    from dropwatch.config import load_config

    video = tmp_path / "v.yaml"
    video.write_text(
        "rig: {name: bench}\n"
        "scene: {polarity: dark, views: {real: [0, 0, 320, 480], mirror: [320, 0, 320, 480]}}\n"
        "stage: {type: sim}\nstrobe: {type: sim}\n"
        "camera: {type: opencv, source: frames.avi}\ndetector: {type: paper}\n")
    ctx = EvalContext(load_config(str(video), sim_registry), sim_registry, quick=True)
    section = budget.run(ctx)
    assert "only be switched off on the simulated rig" in section.unavailable
    assert "camera.read_noise_e" in section.unavailable


def test_few_points_are_the_cube_corners_and_its_centre():
    from dropwatch.geometry.calibration import cube_points_um

    world = cube_points_um((10, 0, -5), 400)
    idx = models.few_points(world)
    assert len(idx) == 9 and len(set(idx.tolist())) == 9
    assert np.allclose(world[idx[-1]], (10, 0, -5))
    assert np.allclose(np.abs(world[idx[:8]] - (10, 0, -5)), 200)
    assert len(models.few_points(world[:20])) == 0  # not all corners: no few-point fit


def test_models_section_shows_the_mirror_model_with_a_lens_best_and_robust_to_few_points(
        realistic_ctx):
    section = models.run(realistic_ctx)
    m = section.figures["models"]
    assert section.figures["against"] == "droplet truth"
    assert set(m) == {"dlt", "refined", "refined+1k", "mirror", "mirror+1k"}
    err = {k: {s: v[s]["held_out"]["mean_3d_um"] for s in ("all", "few")} for k, v in m.items()}
    # The lens is real (2 px at the corner): a model with a lens term beats the plain DLT, and
    # the 14-parameter mirror model loses least when only 9 points are given.
    assert err["mirror+1k"]["all"] < 0.8 * err["dlt"]["all"]
    assert err["mirror+1k"]["few"] < 0.8 * err["dlt"]["few"]
    assert err["mirror+1k"]["few"] == min(e["few"] for e in err.values())
    assert len(section.tables[0].rows) == 10 and "models" in section.plots
