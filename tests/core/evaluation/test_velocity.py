from matplotlib.figure import Figure

from dropwatch.evaluation import velocity


def test_vz_grows_with_drive_voltage_at_the_sims_rate(sim_ctx):
    s = velocity.run(sim_ctx)
    f = s.figures
    per_volt = sim_ctx.config.plugins["strobe"].settings.speed_per_volt_m_s
    assert len(f["points"]) == 3
    vz = [p["vz_mean_m_s"] for p in f["points"]]
    assert vz[0] > vz[1] > vz[2]  # falls faster (more negative vz) as the voltage rises
    assert abs(f["fall_speed_slope_m_s_per_V"] - per_volt) < 0.1 * per_volt
    assert abs(f["vx_slope_m_s_per_V"]) < 0.1 * per_volt  # lateral speed does not change
    assert all(p["cycles_measured"] == f["cycles_per_voltage"] for p in f["points"])
    assert isinstance(s.plots["velocity_vs_voltage"], Figure)


def test_a_strobe_without_voltage_control_gives_a_note(real_strobe_ctx):
    s = velocity.run(real_strobe_ctx)
    assert "points" not in s.figures and "vz_slope_m_s_per_V" not in s.figures
    assert any("set_drive_voltage_V" in n for n in s.notes)
    present = s.figures["present_voltage"]
    assert present["cycles_measured"] > 0 and present["vz_mean_m_s"] < 0
