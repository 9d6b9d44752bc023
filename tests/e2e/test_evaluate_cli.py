"""`dropwatch evaluate` end to end: the report files, every registered section, bad input."""

import json

import pytest

from dropwatch.cli.main import main
from dropwatch.evaluation.sections import section_keys


# Every section's quick run in one process: 57 s on a quiet machine, and past the suite's 120 s
# with the other worker busy (the size section added ~12 s): a hang still ends it.
@pytest.mark.timeout(300)
def test_quick_report_has_every_section_its_figures_and_plots(tmp_path, capsys):
    out = tmp_path / "report"
    assert main(["evaluate", "--quick", "--out", str(out)]) == 0
    doc = json.loads((out / "report.json").read_text())
    assert list(doc["sections"]) == section_keys() and doc["quick"] is True
    html = (out / "report.html").read_text()
    for key, section in doc["sections"].items():
        assert section["figures"], key
        for png in section["plots"]:
            assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f"id='{key}'" in html
    assert html.count("data:image/png;base64,") == sum(len(s["plots"]) for s in
                                                       doc["sections"].values())
    assert "report:" in capsys.readouterr().err


def test_unknown_section_is_a_one_line_error(tmp_path, capsys):
    assert main(["evaluate", "--quick", "--out", str(tmp_path), "--sections", "accuracyy"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'accuracyy' is not a section; valid choices: " in err[0]
