from matplotlib.figure import Figure

from dropwatch.evaluation import Section, timing


def test_timing_is_measured_through_the_monitor(sim_ctx):
    s = timing.run(sim_ctx)
    assert isinstance(s, Section) and s.key == "timing"
    f = s.figures
    assert f["cycles"] == 20
    for step in ("capture", "detection", "location", "total"):
        assert f[f"{step}_median_ms"] > 0
        assert f[f"{step}_p99_ms"] >= f[f"{step}_median_ms"]
    assert f["total_median_ms"] >= f["detection_median_ms"] + f["location_median_ms"]
    assert f["total_median_ms"] >= f["capture_median_ms"]
    assert f["paper_ms"]["total"] == 51.1
    assert [r[0] for r in s.tables[0].rows] == ["capture", "detection", "location", "total"]
    assert isinstance(s.plots["timing_breakdown"], Figure)
    assert any("simulator" in n for n in s.notes)
