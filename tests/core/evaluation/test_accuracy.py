"""The accuracy section (§4.2, Fig. 10) on the simulated rig, quick mode."""

import base64
import json

import numpy as np
import pytest
from matplotlib.figure import Figure

from dropwatch.evaluation import accuracy, calibration_quality, resolution
from dropwatch.storage.report_files import write_report


@pytest.fixture(scope="module")
def section(sim_ctx):
    return accuracy.run(sim_ctx)


def test_paper_grid_drops_the_first_point_of_each_axis():
    pts = accuracy.grid_um((0, 0, 0), 10, 40.0, end_um=200.0)
    assert pts.shape == (1000, 3) and len(np.unique(pts, axis=0)) == 1000
    axis = np.unique(pts[:, 0])
    assert np.allclose(axis, np.arange(-160, 201, 40))  # −200 is the dropped start


def test_quick_run_is_plausible_and_finite(section):
    f = section.figures
    assert f["grid_points"] == 64 and f["located"] == 64 and f["points_per_axis"] == 4
    s = f["vs_stage"]
    assert all(np.isfinite(v) for v in s.values())
    assert 0.01 < s["mean_3d_um"] < 1.0  # the sim locates to a fraction of a micrometre
    for a in "xyz":
        assert s[f"{a}_std_um"] < 1.0 and abs(s[f"{a}_mean_um"]) < 0.5
    # Against the truth: a constant lag of half the (2 µm) backlash per axis, then small noise.
    assert np.allclose(f["truth_offset_um"], 1.0, atol=0.3)
    t = f["vs_truth_offset_removed"]
    assert t["mean_3d_um"] < 0.5 and all(abs(t[f"{a}_mean_um"]) < 1e-9 for a in "xyz")
    d = f["vs_droplet"]
    assert d["mean_3d_um"] < 0.2 and all(abs(d[f"{a}_mean_um"]) < 1e-9 for a in "xyz")
    assert set(section.plots) == {"errors_vs_stage", "errors_vs_truth", "errors_vs_droplet"}
    assert all(isinstance(p, Figure) for p in section.plots.values())
    paper = section.tables[0]
    assert paper.rows[0][1] == 2.7 and paper.rows[0][2] == s["mean_3d_um"]


def test_figures_are_computed_from_the_measured_arrays(ctx):
    res = accuracy.measure_grid(ctx, accuracy.grid_um((0, 0, 0), 2, 200.0))  # 8 points
    f = accuracy.build_section(res).figures
    err = res.measured_um - res.stage_um
    assert f["vs_stage"]["mean_3d_um"] == pytest.approx(np.linalg.norm(err, axis=1).mean())
    assert f["vs_stage"]["z_std_um"] == pytest.approx(err[:, 2].std(ddof=1))
    assert f["vs_stage"]["y_max_abs_um"] == pytest.approx(np.abs(err[:, 1]).max())
    off = (res.measured_um - res.true_stage_um).mean(axis=0)
    assert f["truth_offset_um"] == pytest.approx(off.tolist())


def test_a_sloppier_stage_raises_the_measured_error(ctx, section):
    # Against the stage's reported position the error is dominated by the droplet's jitter
    # (σ 0.25 µm per axis) and the stage's own random positioning error (σ 0.1 µm); a stage ten
    # times sloppier must show in the figures. (The sim camera's read noise is not a useful knob
    # here: doubling it moves the error by < 1 %.) Same optics, so the context's calibration
    # serves (and saves a second calibration).
    sloppy = ctx.variant({"stage": {"position_error_um": 1.0}})
    worse = accuracy.build_section(
        accuracy.measure_grid(ctx, accuracy.paper_grid(ctx), sloppy)).figures["vs_stage"]
    base = section.figures["vs_stage"]
    assert worse["mean_3d_um"] > 2.5 * base["mean_3d_um"]
    assert min(worse[f"{a}_std_um"] for a in "xyz") > 2.5 * max(base[f"{a}_std_um"]
                                                                  for a in "xyz")


def test_report_keeps_the_figures_and_embeds_the_plots(ctx, section, tmp_path):
    sections = [resolution.run(ctx), section, calibration_quality.run(ctx)]
    html = write_report(sections, tmp_path, {"config": "sim", "rig": "sim", "quick": True})
    doc = json.loads((tmp_path / "report.json").read_text())
    for s in sections:
        got = doc["sections"][s.key]
        assert got["figures"] == json.loads(json.dumps(s.figures))
        for name in got["plots"]:
            png = (tmp_path / name).read_bytes()
            assert png.startswith(b"\x89PNG")
    text = html.read_text()
    n_plots = sum(len(s.plots) for s in sections)
    assert text.count("src='data:image/png;base64,") == n_plots == 5
    first = text.split("src='data:image/png;base64,")[1].split("'")[0]
    assert base64.b64decode(first).startswith(b"\x89PNG")
    assert doc["sections"]["accuracy"]["figures"]["vs_stage"]["mean_3d_um"] < 1.0


def test_oracle_floor_is_measured_through_the_same_procedure(sim_ctx):
    from dropwatch.evaluation.oracle import oracle_rig

    section = accuracy.run(sim_ctx)
    f = section.figures
    for key in ("stage", "droplet"):
        floor = f[f"oracle_floor_vs_{key}"]["mean_3d_um"]
        ratio = f[f"mean_3d_over_oracle_floor_vs_{key}"]
        assert ratio == pytest.approx(f[f"vs_{key}"]["mean_3d_um"] / floor)
        # Jitter and stage error dominate both: the detector is near the floor.
        assert 0.0 < floor < 1.0 and 0.7 < ratio < 1.5
    # Against the droplets themselves the measurement is far better than against the stage,
    # whose reported position does not know the droplet's jitter.
    assert f["vs_droplet"]["mean_3d_um"] < 0.5 * f["vs_stage"]["mean_3d_um"]
    rig = oracle_rig(sim_ctx.rig())
    try:
        rig.strobe.set_timing(400.0, 2.0)
        rig.strobe.fire()
        frame = rig.camera.grab(1.0)
        results = rig.detector.detect(frame.image, rig.views, rig.polarity)
    finally:
        rig.close()
    assert [(r.u_px, r.v_px) for r in results] == [tuple(frame.truth["centres_px"][v])
                                                   for v in ("real", "mirror")]


def test_no_oracle_floor_for_a_camera_that_does_not_know_the_centres(sim_ctx, monkeypatch):
    import dataclasses

    class Blind:  # a real camera's frames: no truth
        def __init__(self, camera):
            self.camera = camera

        def grab(self, timeout_s):
            return dataclasses.replace(self.camera.grab(timeout_s), truth=None)

        def close(self):
            self.camera.close()

    build = sim_ctx.rig

    def blind_rig(config=None):
        rig = build(config)
        return dataclasses.replace(rig, camera=Blind(rig.camera))

    monkeypatch.setattr(sim_ctx, "rig", blind_rig)
    assert accuracy.oracle_floor(sim_ctx, accuracy.paper_grid(sim_ctx)[:4]) is None
