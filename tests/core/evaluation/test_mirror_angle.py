import math

import numpy as np
from matplotlib.figure import Figure

from dropwatch.evaluation import mirror_angle


def test_resolution_index_is_smallest_at_45_degrees():
    assert math.isclose(mirror_angle.resolution_index(45.0), 2 * math.sqrt(2))
    theta = np.linspace(20, 70, 101)
    assert theta[np.argmin(mirror_angle.resolution_index(theta))] == 45.0


def test_measured_resolution_changes_with_the_mirror_angle(sim_ctx):
    s = mirror_angle.run(sim_ctx)
    f = s.figures
    assert f["index_min_deg"] == 45.0 and math.isclose(f["index_at_45"], 2 * math.sqrt(2))
    m = {row["mirror_angle_deg"]: row for row in f["measured"]}
    assert sorted(m) == [40.0, 45.0, 50.0]
    for row in m.values():
        for axis in "xyz":
            assert 0.5 < row[f"{axis}_um_per_px"] < 10.0
    # Depth (Y, along the camera axis) is resolved finest with the mirror at 45°.
    assert m[45.0]["y_um_per_px"] < m[40.0]["y_um_per_px"] - 0.01
    assert m[45.0]["y_um_per_px"] < m[50.0]["y_um_per_px"] - 0.01
    assert isinstance(s.plots["mirror_resolution"], Figure)


def test_a_real_camera_gets_the_index_only(sim_ctx, monkeypatch):
    camera = sim_ctx.config.plugins["camera"]
    monkeypatch.setitem(sim_ctx.config.plugins, "camera",
                        type(camera)(camera.role, "usb", camera.settings, camera.key))
    s = mirror_angle.run(sim_ctx)
    assert "measured" not in s.figures and f"{s.figures['index_min_deg']}" == "45.0"
    assert any("not simulated" in n for n in s.notes)
    assert isinstance(s.plots["mirror_resolution"], Figure)
