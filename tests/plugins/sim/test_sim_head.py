"""The simulated print head (issue 17): the nozzles a jet fires, each nozzle's own physics, the
planted faults, crosstalk and the truth a survey is checked against (configs/sim-head.yaml and
the config's errors: test_sim_head_config.py)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from dropwatch import RigContext
from dropwatch.api import HeadLayout, NozzleRow, TruthKey
from dropwatch.types import Polarity, ViewRect
from dropwatch_plugins.sim.flight import sample_droplet
from dropwatch_plugins.sim.scene import seen_many, seen_one

VIEWS = (ViewRect("real", 0, 0, 320, 480), ViewRect("mirror", 320, 0, 320, 480))
EXACT_STAGE = {"backlash_um": (0.0, 0.0, 0.0), "position_error_um": 0.0}
# Two rows of 8 at 180 dpi along 45°: neighbours 100 µm (≈ 40 px) apart in both views.
HEAD = HeadLayout([NozzleRow("A", 8, 141.1, 45.0),
                   NozzleRow("B", 8, 141.1, 45.0, (-550.0, 650.0, 0.0))])
# The stage puts the middle of A1…A6 at the cube's centre.
FIELD_A = (-249.43, -249.43, 0.0)
SPREADS = {"nozzle_speed_spread_m_s": 0.01, "nozzle_angle_spread_deg": 0.05,
           "nozzle_volume_spread": 0.01}


@pytest.fixture
def make_head_rig(registry):
    """make_head_rig(strobe={...}, seed=1, head=HEAD) → (stage, strobe, camera) of a sim rig
    with a head, the stage exact and at FIELD_A."""

    def make(strobe=None, seed=1, head=HEAD, camera=None):
        context = RigContext(polarity=Polarity.DARK, views=VIEWS, config_dir=Path("."),
                             seed=seed, head=head)
        built = []
        for role, overrides in (("stage", EXACT_STAGE), ("strobe", strobe), ("camera", camera)):
            reg = registry.get(role, "sim")
            built.append(reg.factory(reg.settings(**(overrides or {})), context))
        built[0].move_to(*FIELD_A)
        return tuple(built)

    return make


def jet(strobe, camera, ids=None, delay_us=550.0):
    strobe.set_timing(delay_us, 1.0)
    if ids is not None:
        strobe.select_nozzles(ids)
    strobe.fire()
    return camera.grab(timeout_s=1.0)


def by_nozzle(frame) -> dict[str, dict]:
    return {e["nozzle"]: e for e in frame.truth[TruthKey.NOZZLES]}


def test_a_jet_fires_every_selected_nozzle_from_its_own_tip(make_head_rig, blob_centroid):
    stage, strobe, camera = make_head_rig()
    first = jet(strobe, camera)
    assert [e["nozzle"] for e in first.truth[TruthKey.NOZZLES]] == ["A1"]  # before selection
    frame = jet(strobe, camera, ["A5", "A1", "A3"])
    entries = frame.truth[TruthKey.NOZZLES]
    assert [e["nozzle"] for e in entries] == ["A5", "A1", "A3"]  # in the order selected
    tips = HEAD.positions_um(stage.position_um(), ["A5", "A1", "A3"])
    for e, tip in zip(entries, tips):
        assert e[TruthKey.STAGE_UM] == pytest.approx(tuple(tip), abs=1e-9)
        fall = np.subtract(e[TruthKey.DROPLET_UM], e[TruthKey.STAGE_UM])
        # It left its own tip: the drop from the tip is its velocity × the time to mid-flash.
        assert fall == pytest.approx(np.array(e["velocity_m_s"]) * 550.5, abs=1e-6)
        for view in ("real", "mirror"):  # and each droplet is drawn where its truth says
            assert blob_centroid(frame.image, e[TruthKey.CENTRES_PX][view], half=15) == \
                pytest.approx(e[TruthKey.CENTRES_PX][view], abs=0.15)
    # The top-level keys are the first fired nozzle's droplet, for single-droplet code.
    assert frame.truth[TruthKey.CENTRES_PX] == entries[0][TruthKey.CENTRES_PX]
    assert frame.truth[TruthKey.STAGE_UM] == entries[0][TruthKey.STAGE_UM]


def test_every_droplet_of_a_jet_has_its_own_satellites_and_ligament(make_head_rig):
    _, strobe, camera = make_head_rig({"satellite_probability": 1.0, "satellite_count": 2})
    frame = jet(strobe, camera, ["A1", "A3", "A5"])
    for e in frame.truth[TruthKey.NOZZLES]:
        assert e[TruthKey.SATELLITES] == 2 and len(e["satellites_um"]) == 2
        above = np.subtract(e["satellites_um"][0], e[TruthKey.DROPLET_UM])
        assert above[2] == pytest.approx(80.0, rel=0.01)  # trailing its own droplet
    _, strobe, camera = make_head_rig({"break_off_us": 400.0})
    frame = jet(strobe, camera, ["A1", "A3", "A5"], delay_us=200.0)
    lit = np.median(frame.image[300:400, 100:220])
    for e in frame.truth[TruthKey.NOZZLES]:
        assert e["attached"] and e["ligament_length_um"] > 100.0
        # Dark halfway between its own tip and its droplet in the direct view: the tail.
        (tu, tv), (du, dv) = e["nozzle_tip_px"]["real"], e[TruthKey.CENTRES_PX]["real"]
        assert frame.image[int(round((tv + dv) / 2)), int(round((tu + du) / 2))] < 0.6 * lit


def test_an_unknown_nozzle_is_refused_naming_it_and_the_rows(make_head_rig):
    _, strobe, _ = make_head_rig()
    with pytest.raises(ValueError, match=r"no nozzle 'C3' in the head \(rows A1…A8, B1…B8\)"):
        strobe.select_nozzles(["A1", "C3"])
    with pytest.raises(ValueError, match="at least one nozzle"):
        strobe.select_nozzles([])


def test_a_rig_without_a_head_has_no_nozzle_selection(make_rig):
    _, strobe, _, _ = make_rig()
    assert not hasattr(strobe, "select_nozzles") and not hasattr(strobe, "nozzle_truth")


def test_planted_faults_show_in_the_truth_and_the_frame(make_head_rig):
    planted = {"dead_nozzles": ["A2"], "weak_nozzles": {"A3": 0.7},
               "misdirected_nozzles": {"A4": [1.5, -0.5]}}
    _, healthy, _ = make_head_rig(SPREADS)
    _, strobe, camera = make_head_rig({**SPREADS, **planted})
    want, got = healthy.nozzle_truth(), strobe.nozzle_truth()
    assert {k: v["state"] for k, v in got.items() if v["state"] != "ok"} == {
        "A2": "dead", "A3": "weak", "A4": "misdirected"}
    # The same nozzles, with the fault on top of each one's own spread.
    assert got["A2"]["speed_m_s"] is None and got["A2"]["volume_pl"] == 0.0
    assert got["A3"]["speed_m_s"] == pytest.approx(0.7 * want["A3"]["speed_m_s"], rel=1e-12)
    assert got["A3"]["volume_pl"] == pytest.approx(0.7 * want["A3"]["volume_pl"], rel=1e-12)
    assert got["A3"]["angle_x_deg"] == pytest.approx(want["A3"]["angle_x_deg"], abs=1e-12)
    assert got["A4"]["angle_x_deg"] - want["A4"]["angle_x_deg"] == pytest.approx(1.5, abs=1e-9)
    assert got["A4"]["angle_y_deg"] - want["A4"]["angle_y_deg"] == pytest.approx(-0.5, abs=1e-9)
    for nozzle_id in ("A1", "A5", "B1"):
        assert got[nozzle_id] == want[nozzle_id]
    frame = jet(strobe, camera, ["A2", "A3", "A4"])
    seen = by_nozzle(frame)
    assert not seen["A2"][TruthKey.PRESENT]
    u, v = (int(round(x)) for x in seen["A2"][TruthKey.CENTRES_PX]["real"])
    lit = np.median(frame.image[300:400, 100:220])
    assert frame.image[v, u] > 0.9 * lit  # nothing drawn where it would have been
    for nozzle_id in ("A3", "A4"):  # the frame's droplets fly as the truth says (no jitter)
        e, t = seen[nozzle_id], got[nozzle_id]
        assert float(np.linalg.norm(e["velocity_m_s"])) == pytest.approx(t["speed_m_s"],
                                                                          rel=1e-12)
        assert e["angle_x_deg"] == pytest.approx(t["angle_x_deg"], abs=1e-9)
        assert e["volume_pl"] == pytest.approx(t["volume_pl"], rel=1e-12)


def test_crosstalk_changes_a_nozzles_speed_per_fired_neighbour(make_head_rig):
    _, strobe, camera = make_head_rig({"crosstalk_speed_m_s": -0.005})

    def fall(ids, nozzle_id):
        return -by_nozzle(jet(strobe, camera, ids))[nozzle_id]["velocity_m_s"][2]

    alone = fall(["A2"], "A2")
    assert fall(["A1", "A2"], "A2") == pytest.approx(alone - 0.005, abs=1e-12)
    assert fall(["A1", "A2", "A3"], "A2") == pytest.approx(alone - 0.010, abs=1e-12)
    # Nozzles two apart, or in the other row, are no immediate neighbours.
    assert fall(["A2", "A4", "B2", "B3"], "A2") == pytest.approx(alone, abs=1e-12)
    assert strobe.nozzle_truth()["A2"]["speed_m_s"] == pytest.approx(math.hypot(
        alone, *by_nozzle(jet(strobe, camera, ["A2"]))["A2"]["velocity_m_s"][:2]), rel=1e-12)


def test_the_nozzles_spread_is_drawn_from_the_seed(make_head_rig, make_rig):
    def speeds(seed, sigma):
        t = make_head_rig({"nozzle_speed_spread_m_s": sigma}, seed=seed)[1].nozzle_truth()
        return np.array([t[i]["speed_m_s"] for i in HEAD.ids])

    nominal = speeds(5, 0.0)
    assert np.ptp(nominal) == pytest.approx(0.0, abs=1e-12)
    once, again, other = speeds(5, 0.01), speeds(5, 0.01), speeds(6, 0.01)
    np.testing.assert_array_equal(once, again)
    assert not np.allclose(once, other)
    # Each nozzle keeps its draw when the spread changes: twice the σ, twice the offset.
    np.testing.assert_allclose(speeds(5, 0.02) - nominal, 2.0 * (once - nominal), rtol=1e-6,
                               atol=1e-12)
    # The head's draws come from a stream of their own: the first nozzle's droplets (at the
    # head's reference, no spread) are the one-nozzle rig's, draw for draw.
    jitter = {"position_jitter_um": 1.0, "speed_jitter_m_s": 0.01}
    stage, strobe, camera, _ = make_rig(seed=5, stage=EXACT_STAGE, strobe=jitter)
    stage.move_to(*FIELD_A)
    _, head_strobe, head_camera = make_head_rig({**jitter, "crosstalk_speed_m_s": 0.0},
                                                seed=5)
    for _ in range(2):
        plain = jet(strobe, camera).truth
        head = jet(head_strobe, head_camera, ["A1"]).truth
        assert head[TruthKey.DROPLET_UM] == plain[TruthKey.DROPLET_UM]


def test_the_drive_voltage_moves_every_nozzle(make_head_rig):
    _, strobe, camera = make_head_rig({**SPREADS, "weak_nozzles": {"A3": 0.75}})
    before = strobe.nozzle_truth()
    strobe.set_drive_voltage_V(44.0)  # +2 V at 0.05 m/s per V
    after = strobe.nozzle_truth()
    for nozzle_id in ("A1", "A3", "B8"):
        b, a = before[nozzle_id], after[nozzle_id]
        tx, ty = (math.tan(math.radians(b[k])) for k in ("angle_x_deg", "angle_y_deg"))
        fall = b["speed_m_s"] / math.sqrt(1.0 + tx * tx + ty * ty)
        # The fall speed gains 0.10 m/s (× a weak nozzle's factor); the lateral speed is held.
        gain = 0.10 * (0.75 if nozzle_id == "A3" else 1.0)
        assert a["speed_m_s"] == pytest.approx(math.hypot(fall * tx, fall * ty, fall + gain),
                                               rel=1e-12)
        assert a["volume_pl"] == b["volume_pl"]  # volume_per_volt_pl is 0 here
    e = by_nozzle(jet(strobe, camera, ["A3"]))["A3"]
    assert float(np.linalg.norm(e["velocity_m_s"])) == pytest.approx(after["A3"]["speed_m_s"],
                                                                      rel=1e-12)


def test_a_head_frame_carries_every_truth_key_and_each_nozzles_keys(make_head_rig):
    _, strobe, camera = make_head_rig()
    truth = jet(strobe, camera, ["A1", "A2"]).truth
    assert set(TruthKey) <= set(truth)
    for e in truth[TruthKey.NOZZLES]:
        assert {"nozzle", "present", "droplet_um", "stage_um", "centres_px", "diameter_px",
                "velocity_m_s", "volume_pl", "diameter_um", "satellites", "angle_x_deg",
                "angle_y_deg"} <= set(e)


def test_a_heads_batched_optics_agree_with_the_pointwise_ones(make_head_rig):
    _, strobe, camera = make_head_rig({"satellite_probability": 1.0, "satellite_count": 2},
                                      camera={"distortion_corner_px": 2.0})
    frame = jet(strobe, camera, ["A1", "A4", "A6", "B2"])
    world = camera.world
    fired = [(HEAD.index(e["nozzle"]), e) for e in frame.truth[TruthKey.NOZZLES]]
    tips = [np.array(e[TruthKey.STAGE_UM]) for _, e in fired]
    droplets = [sample_droplet(world.head.flight_for(world.flight, i), tip, 550.0, 1.0, 1,
                               np.random.default_rng(i)) for (i, _), tip in zip(fired, tips)]
    for view in ("real", "mirror"):
        for a, b in zip(seen_many(camera.rig, view, tips, droplets),
                        [seen_one(camera.rig, view, t, d) for t, d in zip(tips, droplets)]):
            np.testing.assert_allclose(a.centre_px, b.centre_px, rtol=0, atol=1e-9)
            np.testing.assert_allclose(a.smear_px, b.smear_px, rtol=0, atol=1e-9)
            np.testing.assert_allclose(a.jacobian, b.jacobian, rtol=1e-12, atol=0)
            assert (a.scale_px_per_um, a.sigma_px, a.tip_scale_px_per_um) == pytest.approx(
                (b.scale_px_per_um, b.sigma_px, b.tip_scale_px_per_um), rel=1e-12)
            assert len(a.satellites) == len(b.satellites) == 2
            for (pa, sa, ja), (pb, sb, jb) in zip(a.satellites, b.satellites):
                np.testing.assert_allclose(pa, pb, rtol=0, atol=1e-9)
                assert sa == pytest.approx(sb, rel=1e-12)
                np.testing.assert_allclose(ja, jb, rtol=1e-12, atol=0)
