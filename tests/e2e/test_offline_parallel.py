"""`measure` and `detect` with --jobs: the worker processes give the same CSV, byte for byte, as
the in-process pass, bad frames stay per-row statuses, a dead worker is one line naming the rows
lost, and a bad --jobs is one line, exit 2."""

from __future__ import annotations

import csv
import logging
import os

import pytest

from dropwatch.cli.main import main
from dropwatch.offline import measure_dataset_pooled

from cli_helpers import read_csv, run

EXIT_RUNTIME, EXIT_INPUT = 1, 2
CHUNK_ROWS = 4  # the 33-row dataset below is then 9 chunks, enough for 2 workers
CRASH_LINE = 12  # manifest line whose chunk kills its worker


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A 3×3×3 grid plus 2 monitoring frames at 2 delays, with a truncated and a missing frame
    put in, and a calibration made from its grid rows."""
    root = tmp_path_factory.mktemp("parallel")
    ds, cal = root / "grid", root / "cal.yaml"
    assert main(["simulate", "--out", str(ds), "--grid", "3", "--span-um", "300",
                 "--frames", "2", "--seed", "3"]) == 0
    assert main(["calibrate", "--dataset", str(ds), "--out", str(cal)]) == 0
    rows = read_csv(ds / "manifest.csv")
    good = (ds / rows[0]["image"]).read_bytes()
    (ds / "cut.png").write_bytes(good[: len(good) // 3])
    bad = [{**rows[0], "image": "cut.png"}, {**rows[1], "image": "gone.png"}]
    with open(ds / "manifest.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows[:6] + bad + rows[6:])
    return {"ds": ds, "cal": cal, "rows": len(rows) + 2}


@pytest.fixture
def small_chunks(recorded, monkeypatch):
    """Chunks small enough that the test dataset goes to the pool."""
    monkeypatch.setattr(measure_dataset_pooled, "CHUNK_ROWS", CHUNK_ROWS)
    assert measure_dataset_pooled.use_pool(recorded["rows"], 2)


def _both(capsys, tmp_path, caplog, *argv):
    """The command's CSV with --jobs 1 and --jobs 2, and what the second logged."""
    out = {}
    for jobs in (1, 2):
        caplog.clear()
        path = tmp_path / f"jobs{jobs}.csv"
        with caplog.at_level(logging.INFO, logger="dropwatch.offline.measure_dataset_pooled"):
            code, _, err = run(capsys, *argv, "--out", path, "--jobs", jobs)
        assert code == 0, err
        out[jobs] = path.read_bytes()
    return out, caplog.text


def test_measure_on_two_workers_writes_the_same_csv(recorded, small_chunks, capsys, tmp_path,
                                                    caplog):
    out, logged = _both(capsys, tmp_path, caplog, "measure", "--dataset", recorded["ds"],
                        "--calibration", recorded["cal"])
    assert "on 2 worker processes" in logged  # the pool was used, not the in-process pass
    assert out[1] == out[2]
    rows = read_csv(tmp_path / "jobs2.csv")
    assert len(rows) == recorded["rows"]
    status = {r["image"]: r["status"] for r in rows}
    assert status.pop("cut.png") == status.pop("gone.png") == "no_frame"
    assert set(status.values()) == {"ok"}


def test_detect_on_two_workers_writes_the_same_csv(recorded, small_chunks, capsys, tmp_path,
                                                   caplog):
    out, logged = _both(capsys, tmp_path, caplog, "detect", "--dataset", recorded["ds"])
    assert "on 2 worker processes" in logged
    assert out[1] == out[2]
    assert len(read_csv(tmp_path / "jobs2.csv")) == 2 * recorded["rows"]


def test_a_small_dataset_stays_in_process(recorded, capsys, tmp_path, caplog):
    assert not measure_dataset_pooled.use_pool(recorded["rows"], 2)  # default chunks: too few rows
    with caplog.at_level(logging.INFO, logger="dropwatch.offline.measure_dataset_pooled"):
        code, _, _ = run(capsys, "detect", "--dataset", recorded["ds"], "--out",
                         tmp_path / "d.csv", "--jobs", 2)
    assert code == 0 and "worker processes" not in caplog.text


def crash_at_line(start: int, stop: int):
    """A measure chunk that kills its worker process when it holds CRASH_LINE (run in the
    worker: imported there by name)."""
    rows = measure_dataset_pooled._worker["dataset"].rows[start:stop]
    if any(r.line == CRASH_LINE for r in rows):
        os._exit(3)
    return measure_dataset_pooled._measure_chunk(start, stop)


def test_a_dead_worker_is_one_line_naming_the_rows_lost(recorded, small_chunks, capsys,
                                                        tmp_path, monkeypatch):
    monkeypatch.setitem(measure_dataset_pooled.CHUNK_FUNCTIONS, "measured", crash_at_line)
    out = tmp_path / "m.csv"
    code, _, err = run(capsys, "measure", "--dataset", recorded["ds"], "--calibration",
                       recorded["cal"], "--out", out, "--jobs", 2)
    assert code == EXIT_RUNTIME
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("dropwatch: error: a worker process died")
    # Chunks finished before the crash are written, under a name that says the CSV is partial;
    # the message names everything after them.
    last = recorded["rows"] + 1  # manifest lines start at 2, after the header
    assert not out.exists()
    written = read_csv(tmp_path / "m.csv.partial")
    first_lost = len(written) + 2
    assert first_lost <= CRASH_LINE
    assert f"manifest lines {first_lost}–{last} ({last - first_lost + 1} rows" in lines[0]
    assert "were not measured" in lines[0]
    assert lines[0].endswith(f"{out}.partial holds the rows before them, {out} was not written")


@pytest.mark.parametrize("jobs", ["0", "-1", "two", "1.5", ""])
def test_bad_jobs_is_one_line_exit_2(recorded, capsys, tmp_path, jobs):
    for argv in (["measure", "--dataset", recorded["ds"], "--calibration", recorded["cal"]],
                 ["detect", "--dataset", recorded["ds"]]):
        code, _, err = run(capsys, *argv, "--out", tmp_path / "x.csv", "--jobs", jobs)
        assert code == EXIT_INPUT
        assert err.count("\n") == 1
        assert err.startswith(f"dropwatch: error: --jobs: {jobs!r} is invalid")
    assert not (tmp_path / "x.csv").exists()
