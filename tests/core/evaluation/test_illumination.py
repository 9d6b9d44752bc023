from matplotlib.figure import Figure

from dropwatch.evaluation import illumination


def test_accuracy_with_and_without_ambient_light(sim_ctx):
    s = illumination.run(sim_ctx)
    f = s.figures
    assert f["dark"]["ambient_light"] == 0.0
    assert 0.0 < f["ambient"]["ambient_light"] < 0.5
    for name in ("dark", "ambient"):
        r = f[name]
        assert r["points"] == 8 and r["located"] == 8
        assert 0.0 < r["mean_error_um"] < 5.0
    # Each condition is its own measurement (its own calibration and frames).
    assert f["dark"]["mean_error_um"] != f["ambient"]["mean_error_um"]
    assert len(s.tables[0].rows) == 2
    assert isinstance(s.plots["illumination_accuracy"], Figure)
    assert any("operator" in n for n in s.notes)


def test_the_ambient_variant_really_reaches_the_camera(sim_ctx):
    config = sim_ctx.variant({"camera": {"ambient_light": illumination.AMBIENT_LIGHT}})
    assert config.plugins["camera"].settings.ambient_light == illumination.AMBIENT_LIGHT
    rig = sim_ctx.rig(config)
    try:
        assert rig.camera.renderer is not None
        assert rig.camera.settings.ambient_light == illumination.AMBIENT_LIGHT
    finally:
        rig.close()
