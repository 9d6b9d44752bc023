"""A survey's files (dropwatch.survey.report, .printer_files) and its resumable state: the mask
file in its documented format, the Klipper macro read the way Klipper reads a config (its
configfile strips from '#', a RawConfigParser with ';'/'#' inline comments, gcode_macro's
variables by ast.literal_eval), the CSV/JSON/HTML in the head's order, and the state's round
trip."""

import ast
import configparser
import csv
import json
import math

import pytest

from dropwatch.config import SurveySection
from dropwatch.nozzles import HeadLayout, NozzleRow
from dropwatch.survey.head_health import judge_head
from dropwatch.survey.nozzle_measures import CycleSample, NozzleMeasure
from dropwatch.survey.printer_files import (GCODE_FILE, KLIPPER_FILE, MASK_FILE, MACRO)
from dropwatch.survey.report import COLUMNS, write_survey
from dropwatch.survey.state import STATE_FILE, StateError, SurveyState, load_state
from dropwatch.survey.trims import drive_trims

LAYOUT = HeadLayout([NozzleRow("A", 6, 100.0), NozzleRow("B", 4, 100.0, offset_um=(0, 500, 0))])
BAD = {"A2": "dead", "A5": "weak", "B3": "misdirected"}


def measures():
    out = []
    for i, nid in enumerate(LAYOUT.ids):
        speed = 1.0 + 0.001 * i
        ax = 1.5 if nid == "B3" else 0.01 * i
        if nid == "A5":
            speed = 0.7
        if nid == "A2":
            out.append(NozzleMeasure(nid, 1, 5, 0, 5, 0.0, 0))
            continue
        out.append(NozzleMeasure(nid, 1 if nid[0] == "A" else 2, 5, 5, 0, 1.0, 5, speed, 0.001,
                                 ax, 0.0, abs(ax), 0.5, -0.5, 5, 100.0, 1.0, 0.0))
    return out


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    out = tmp_path_factory.mktemp("survey")
    ms = measures()
    health = judge_head(ms, SurveySection())
    trims = drive_trims(ms, health, 0.05)
    write_survey(LAYOUT, ms, health, trims, out, {"rig": "t", "config": "c.yaml",
                                                  "created": "now", "droplets": 5,
                                                  "speed_per_volt_m_s": 0.05})
    return out, health


def test_the_mask_file_has_one_line_per_row_with_a_digit_per_nozzle(written):
    out, health = written
    assert {v.nozzle: v.state.value for v in health.bad()} == BAD
    lines = [ln for ln in (out / MASK_FILE).read_text().splitlines() if not ln.startswith("#")]
    assert lines == ["A 101101", "B 1101"]


def test_klipper_reads_the_macro_with_the_mask_and_the_bad_nozzles(written):
    out, _ = written
    text = (out / KLIPPER_FILE).read_text()
    # klippy/configfile.py: everything from '#' on a line is dropped, then a RawConfigParser
    stripped = "\n".join(line.split("#", 1)[0] for line in text.splitlines())
    parser = configparser.RawConfigParser(strict=False, inline_comment_prefixes=(";", "#"))
    parser.read_string(stripped)
    section = f"gcode_macro {MACRO}"
    assert parser.sections() == [section]
    variables = {o[len("variable_"):]: ast.literal_eval(parser.get(section, o))
                 for o in parser.options(section) if o.startswith("variable_")}
    assert all(name == name.lower() for name in variables)  # Klipper's rule for variables
    assert variables["mask"] == {"A": "101101", "B": "1101"}
    assert variables["bad"] == ["A2", "A5", "B3"]
    assert variables["states"] == BAD
    gcode = parser.get(section, "gcode").strip()
    assert gcode.startswith("{action_respond_info(") and "3 of 10" in gcode
    assert "description" in parser.options(section)


def test_the_gcode_snippet_carries_the_mask_in_comments_and_a_message(written):
    out, _ = written
    lines = (out / GCODE_FILE).read_text().splitlines()
    assert "; NOZZLE_MASK ROW=A MASK=101101" in lines and "; NOZZLE_MASK ROW=B MASK=1101" in lines
    assert [ln for ln in lines if not ln.startswith(";")] == [
        "M117 dropwatch: 3 of 10 nozzles masked"]


def test_the_csv_and_json_list_every_nozzle_in_the_head_s_order(written):
    out, health = written
    with open(out / "survey.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == list(COLUMNS)
    assert [r["nozzle"] for r in rows] == list(LAYOUT.ids)
    assert {r["nozzle"]: r["state"] for r in rows if r["state"] != "ok"} == BAD
    assert rows[1]["speed_m_s"] == "" and rows[1]["trim_V"] == ""  # dead: no speed, no trim
    doc = json.loads((out / "survey.json").read_text())
    assert [b["nozzle"] for b in doc["bad"]] == ["A2", "A5", "B3"]
    assert doc["counts"] == {"ok": 7, "dead": 1, "weak": 1, "misdirected": 1, "unknown": 0}
    assert doc["limits"]["max_angle_deg"] == SurveySection().max_angle_deg


def test_the_trims_csv_has_the_jetting_nozzles(written):
    out, health = written
    with open(out / "trims.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["nozzle"] for r in rows] == [n for n in LAYOUT.ids if n != "A2"]
    a5 = next(r for r in rows if r["nozzle"] == "A5")
    assert float(a5["trim_V"]) == pytest.approx((health.median_speed_m_s - 0.7) / 0.05,
                                                rel=1e-5)


def test_the_page_holds_the_map_in_row_order_and_the_plots_embedded(written):
    out, _ = written
    page = (out / "survey.html").read_text()
    titles = [t.split(":")[0] for t in page.split("title='")[1:] if t[:1] in "AB"]
    assert titles == list(LAYOUT.ids)
    assert "A2: dead" in page and "B3: misdirected" in page
    assert page.count("data:image/png;base64,") == 1


def test_the_state_round_trips_and_a_foreign_file_is_one_line(tmp_path):
    notes = {2: {"strays": 1, "ambiguous_frames": 2, "ambiguities": ["A1, A3: merged"]}}
    state = SurveyState({"config": "x", "calibration": "y", "droplets": 3},
                        {2: {"A1": [CycleSample(0, "ok", "missing", (1.0, 2.0, 3.0))]}}, 0.05,
                        notes)
    state.save(tmp_path)
    back = load_state(tmp_path)
    assert back.key == state.key and back.speed_per_volt_m_s == 0.05 and back.notes == notes
    assert back.fields[2]["A1"][0].first_um == (1.0, 2.0, 3.0)
    assert math.isnan(back.fields[2]["A1"][0].volume_pl)
    assert load_state(tmp_path / "none") is None
    (tmp_path / STATE_FILE).write_text("{}")
    with pytest.raises(StateError, match="cannot resume from it"):
        load_state(tmp_path)


def test_the_page_names_the_droplets_it_could_not_attribute(tmp_path):
    ms = measures()
    health = judge_head(ms, SurveySection())
    fields = [{"field": 1, "name": "A1-6", "strays": 2, "ambiguous_frames": 1,
               "ambiguities": ["A3, A5: one blob in the mirror view"]},
              {"field": 2, "name": "B1-4", "strays": 0, "ambiguous_frames": 0,
               "ambiguities": []}]
    write_survey(LAYOUT, ms, health, (), tmp_path, {"fields_surveyed": fields})
    page = (tmp_path / "survey.html").read_text()
    assert "field A1-6: 2 droplets traced to no fired nozzle, 1 frames" in page
    assert "A3, A5: one blob in the mirror view" in page and "field B1-4" not in page
    assert json.loads((tmp_path / "survey.json").read_text())["fields_surveyed"] == fields
