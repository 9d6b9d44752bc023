"""Output files are complete under their own name or say they are not (issue 15, item 6): a
report cut short leaves the previous report's files whole and no half-written one, and a file
written with keep_partial is left as NAME.partial, named in the exception."""

import matplotlib
import pytest
from matplotlib.figure import Figure

from dropwatch.storage.partial_files import renamed_when_complete
from dropwatch.storage.report_files import Section, write_report

matplotlib.use("Agg")


class InterruptedFigure(Figure):
    """A plot whose rendering is where Ctrl-C lands."""

    def savefig(self, *args, **kwargs):
        raise KeyboardInterrupt


def plot(y) -> Figure:
    fig = Figure()
    fig.add_subplot().plot([0, 1], y)
    return fig


def test_a_report_cut_short_leaves_the_previous_one_whole(tmp_path):
    write_report([Section("a", "A", figures={"x": 1.0}, plots={"p": plot([1, 0])})], tmp_path,
                 {})
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    assert sorted(before) == ["a-p.png", "report.html", "report.json"]
    # The first section's new plot is made, the second's is interrupted: nothing may change.
    sections = [Section("a", "A", figures={"x": 2.0}, plots={"p": plot([0, 1])}),
                Section("b", "B", plots={"q": InterruptedFigure()})]
    with pytest.raises(KeyboardInterrupt):
        write_report(sections, tmp_path, {})
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before


def test_a_file_cut_short_is_left_under_its_partial_name(tmp_path):
    out = tmp_path / "m.csv"
    out.write_text("old, complete\n")
    with pytest.raises(KeyboardInterrupt) as info:
        with renamed_when_complete(out, keep_partial=True) as fh:
            fh.write("header\nrow 1\n")
            raise KeyboardInterrupt
    assert out.read_text() == "old, complete\n"
    assert (tmp_path / "m.csv.partial").read_text() == "header\nrow 1\n"
    assert info.value.__notes__ == [f"{out}.partial holds what was done; {out} was not written"]
    with renamed_when_complete(out, keep_partial=True) as fh:
        fh.write("header\nrow 1\nrow 2\n")
    assert out.read_text() == "header\nrow 1\nrow 2\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.csv"]


def test_a_file_cut_short_without_keep_partial_leaves_nothing(tmp_path):
    out = tmp_path / "r.json"
    with pytest.raises(RuntimeError):
        with renamed_when_complete(out) as fh:
            fh.write("{")
            raise RuntimeError("disk")
    assert list(tmp_path.iterdir()) == []
