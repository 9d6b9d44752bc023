"""configs/sim-head.yaml (issue 17): it builds, plants its faults, its fields of view fit both
views, the detectors find a droplet under its row of tips; and the head's config errors."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from dropwatch.api import TruthKey
from dropwatch.config import ConfigError, load_config
from dropwatch.head.fields import plan_fields
from dropwatch.monitor.rig import RigError, build_rig
from dropwatch.types import DetectStatus

ROOT = Path(__file__).resolve().parents[3]
SIM_HEAD = ROOT / "configs" / "sim-head.yaml"


def _config_with(tmp_path, **strobe):
    data = yaml.safe_load(SIM_HEAD.read_text())
    data["strobe"].update(strobe)
    data["record"]["path"] = str(tmp_path / "run.sqlite")
    path = tmp_path / "rig.yaml"
    path.write_text(yaml.safe_dump(data, allow_unicode=True))
    return path


def test_config_errors_name_the_nozzle_and_the_key(tmp_path, registry):
    config = load_config(_config_with(tmp_path, dead_nozzles=["A9", "C40"]), registry)
    with pytest.raises(RigError) as info:
        build_rig(config, registry)
    text = str(info.value)
    assert "\n" not in text
    assert text == ("strobe (sim): cannot start: dead_nozzles: no nozzle 'C40' in the head "
                    "(rows A1…A32, B1…B32)")
    for bad, words in (({"weak_nozzles": {"A3": 1.2}}, ["strobe", "weak_nozzles",
                                                         "(0, 1)", "1.2"]),
                       ({"weak_nozzles": {"A9": 0.7}}, ["A9", "dead_nozzles",
                                                         "weak_nozzles"]),
                       ({"misdirected_nozzles": {"9A": [1.0, 0.0]}}, ["9A", "nozzle id"])):
        with pytest.raises(ConfigError) as info:
            load_config(_config_with(tmp_path, **bad), registry)
        assert "\n" not in str(info.value)
        assert all(w in str(info.value) for w in words), str(info.value)
    # Without a head the planted nozzles cannot be honoured: a one-line error, not a no-op.
    data = yaml.safe_load((ROOT / "configs" / "sim.yaml").read_text())
    data["strobe"]["weak_nozzles"] = {"A1": 0.7}
    data["record"]["path"] = str(tmp_path / "run.sqlite")
    (tmp_path / "one.yaml").write_text(yaml.safe_dump(data, allow_unicode=True))
    with pytest.raises(RigError, match=r"^strobe \(sim\): cannot start: weak_nozzles need a "
                                       r"head of many nozzles: add a head: section"):
        build_rig(load_config(tmp_path / "one.yaml", registry), registry)


@pytest.fixture(scope="module")
def sim_head_rig(registry):
    config = load_config(SIM_HEAD, registry)
    rig = build_rig(config, registry)
    yield config, rig
    rig.close()


def test_sim_head_yaml_plants_its_faults_and_every_field_fits_both_views(sim_head_rig):
    config, rig = sim_head_rig
    head = config.core.head
    states = {}
    for nozzle_id, t in rig.strobe.nozzle_truth().items():
        states.setdefault(t["state"], []).append(nozzle_id)
    assert {k: sorted(v) for k, v in states.items() if k != "ok"} == {
        "dead": ["A9", "B20"], "weak": ["A14", "B5"], "misdirected": ["A22", "B27"]}
    assert len(states["ok"]) == 58
    fields = plan_fields(head.layout(), span_um=head.field_span_um,
                         centre_um=config.core.calibration.centre_um,
                         fire_every=head.fire_every)
    assert sorted(n for f in fields for n in f.nozzles) == sorted(head.layout().ids)
    views = {v.name: v for v in rig.views}
    m = config.core.monitor
    for field in fields:
        rig.stage.move_to(*field.reference_um)  # the stage's travel reaches every field
        for delay_us in m.delays_us:
            for pattern in field.patterns:
                rig.strobe.set_timing(delay_us, m.pulse_width_us)
                rig.strobe.select_nozzles(pattern)
                rig.strobe.fire()
                entries = rig.camera.grab(1.0).truth[TruthKey.NOZZLES]
                assert [e["nozzle"] for e in entries] == list(pattern)
                for e in entries:
                    for name, (u, v) in e[TruthKey.CENTRES_PX].items():
                        r, half = views[name], e[TruthKey.DIAMETER_PX][name] / 2.0
                        margin = min(u - r.x_px, r.x_px + r.w_px - u, v - r.y_px,
                                     r.y_px + r.h_px - v) - half
                        assert margin >= 30.0, (field.name, e["nozzle"], name, margin)


@pytest.mark.parametrize("detector_type", ["fast", "paper"])
def test_detectors_find_one_fired_droplet_under_a_row_of_tips(sim_head_rig, registry,
                                                              detector_type):
    config, rig = sim_head_rig
    reg = registry.get("detector", detector_type)
    detector = (rig.detector if detector_type == config.plugins["detector"].type
                else reg.factory(reg.settings(), rig.context))
    rig.stage.move_to(-249.43, -249.43, 0.0)  # field A1-6: A1…A7's tips in both views
    for delay_us in config.core.monitor.delays_us:
        rig.strobe.set_timing(delay_us, 2.0)
        rig.strobe.select_nozzles(["A3"])
        rig.strobe.fire()
        frame = rig.camera.grab(1.0)
        assert len(frame.truth[TruthKey.NOZZLES]) == 1
        for r in detector.detect(frame.image, rig.views, rig.polarity):
            assert r.status is DetectStatus.OK, (delay_us, r)
            assert (r.u_px, r.v_px) == pytest.approx(frame.truth[TruthKey.CENTRES_PX][r.view],
                                                     abs=0.5)
