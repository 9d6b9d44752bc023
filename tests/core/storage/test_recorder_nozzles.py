"""The record on a head of many nozzles: a nozzle per droplet row, and a record written before
heads gains the column and the per-nozzle table as it is opened."""

import sqlite3

from dropwatch.storage import recorder as recorder_module
from dropwatch.storage.recorder import Recorder
from dropwatch.types import CycleRecord, Droplet, DropletStatus, NozzleCycle, Velocity


def head_record(cycle):
    cycles = []
    for n, status in (("A1", DropletStatus.OK), ("A2", DropletStatus.MISSING)):
        ds = tuple(Droplet(cycle, 0, 0.0, t, status, nozzle=n) for t in (400.0, 700.0))
        v = Velocity(0.0, 0.0, -6.0) if status is DropletStatus.OK else None
        cycles.append(NozzleCycle(n, ds, v, None, "" if v else "clogged"))
    stray = Droplet(cycle, 0, 0.0, 400.0, DropletStatus.OK, 1.0, 2.0, 3.0)
    return CycleRecord(cycle, 0.0, tuple(d for c in cycles for d in c.droplets), None, (),
                       {"total_s": 0.01}, None, tuple(cycles), (stray,))


def test_a_record_from_before_heads_gains_the_nozzle_column_and_table(tmp_path):
    path = tmp_path / "old.sqlite"
    columns = recorder_module.COLUMNS
    with sqlite3.connect(path) as old:  # as the record was before issue 17
        old.execute(f"CREATE TABLE droplets ({', '.join(columns['droplets'][:-1])})")
    rec = Recorder(path)
    rec.record(head_record(0))
    rec.close()
    db = sqlite3.connect(path)
    assert [r[1] for r in db.execute("PRAGMA table_info(droplets)")] == columns["droplets"]
    assert columns["droplets"][-1] == "nozzle"
    # each nozzle's droplets, then the stray that traces to no fired nozzle (NULL)
    assert db.execute("SELECT nozzle, status FROM droplets ORDER BY rowid").fetchall() == [
        ("A1", "ok"), ("A1", "ok"), ("A2", "missing"), ("A2", "missing"), (None, "ok")]
    assert db.execute("SELECT nozzle, speed_m_s, fault FROM nozzle_cycles").fetchall() == [
        ("A1", 6.0, None), ("A2", None, "clogged")]
