"""`dropwatch evaluate` end to end: the report files, every registered section, bad input."""

import json

from dropwatch.cli import evaluate_command
from dropwatch.cli.main import main
from dropwatch.evaluation.sections import section_keys


# Two sections with plots through the whole command: every section's own figures are asserted
# by its tests in tests/core/evaluation, on the same quick context, so running all of them here
# again (57 s on a quiet machine) would measure nothing new.
REPORTED = ["timing", "velocity"]


def test_quick_report_has_its_sections_figures_and_plots(tmp_path, capsys):
    out = tmp_path / "report"
    assert main(["evaluate", "--quick", "--out", str(out), "--sections", ",".join(REPORTED)]) == 0
    doc = json.loads((out / "report.json").read_text())
    assert list(doc["sections"]) == REPORTED and doc["quick"] is True
    html = (out / "report.html").read_text()
    for key, section in doc["sections"].items():
        assert section["figures"] and section["plots"], key
        for png in section["plots"]:
            assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f"id='{key}'" in html
    assert html.count("data:image/png;base64,") == sum(len(s["plots"]) for s in
                                                       doc["sections"].values())
    assert "report:" in capsys.readouterr().err


def test_without_sections_the_report_runs_every_registered_section():
    assert evaluate_command._keys(None) == section_keys() == evaluate_command._keys("")
    assert {"accuracy", "targets", "size", "closed_loop"} <= set(section_keys())


def test_unknown_section_is_a_one_line_error(tmp_path, capsys):
    assert main(["evaluate", "--quick", "--out", str(tmp_path), "--sections", "accuracyy"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'accuracyy' is not a section; valid choices: " in err[0]
