"""The shared check of a path a command will write (issue 15 item 5): one line naming the path
and what is wrong, before any work. Every case here fails for root too, except the read-only
file, which only a non-root user can be refused (root writes read-only files)."""

from __future__ import annotations

import os

import pytest

from dropwatch.storage.faults import StorageError
from dropwatch.storage.paths import check_file_output, check_folder_output


def refused(check, *args) -> str:
    with pytest.raises(StorageError) as info:
        check(*args)
    assert "\n" not in str(info.value)
    return str(info.value)


def test_a_file_output_that_can_be_written_is_accepted_without_creating_anything(tmp_path):
    (tmp_path / "old.csv").write_text("x\n")
    for path in (tmp_path / "new.csv", tmp_path / "old.csv", tmp_path / "a" / "b" / "c.csv"):
        assert check_file_output(path, "--out") == path
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old.csv"]


def test_a_file_output_that_is_a_folder_or_under_a_file_is_one_line(tmp_path):
    (tmp_path / "f").write_text("")
    assert refused(check_file_output, tmp_path, "--out") == \
        f"--out {tmp_path}: is a folder, not a file; use a file path"
    assert refused(check_file_output, tmp_path / "f" / "x.csv", "--out") == \
        f"--out {tmp_path / 'f' / 'x.csv'}: its folder {tmp_path / 'f'} is a file, not a folder"
    deep = tmp_path / "f" / "sub" / "x.csv"
    assert refused(check_file_output, deep, "--out") == (
        f"--out {deep}: cannot create its folder {tmp_path / 'f' / 'sub'} ({tmp_path / 'f'} is "
        "a file, not a folder)")


def test_a_file_output_that_is_a_symlink_loop_or_a_fifo_is_one_line(tmp_path):
    (tmp_path / "loop.csv").symlink_to("loop.csv")
    assert refused(check_file_output, tmp_path / "loop.csv", "--out") == \
        f"--out {tmp_path / 'loop.csv'}: is a symlink loop"
    os.mkfifo(tmp_path / "pipe.csv")
    assert refused(check_file_output, tmp_path / "pipe.csv", "record") == \
        f"record {tmp_path / 'pipe.csv'}: is a FIFO, not a regular file"


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes read-only files and folders (CI runs "
                                              "as root); the type checks above hold for root")
def test_a_read_only_file_or_folder_is_one_line(tmp_path):
    (tmp_path / "ro.csv").write_text("")
    (tmp_path / "ro.csv").chmod(0o444)
    assert refused(check_file_output, tmp_path / "ro.csv", "--out") == \
        f"--out {tmp_path / 'ro.csv'}: the file is read-only; use another --out path"
    (tmp_path / "locked").mkdir(mode=0o555)
    inside = tmp_path / "locked" / "x.csv"
    assert refused(check_file_output, inside, "--out") == \
        f"--out {inside}: its folder {tmp_path / 'locked'} cannot be written"
    assert refused(check_folder_output, tmp_path / "locked", "--out") == \
        f"--out {tmp_path / 'locked'}: the folder cannot be written"


def test_a_folder_output_that_is_a_file_or_under_one_is_one_line(tmp_path):
    (tmp_path / "f").write_text("")
    assert check_folder_output(tmp_path / "new" / "report", "--out") == \
        tmp_path / "new" / "report"
    assert not (tmp_path / "new").exists()
    assert refused(check_folder_output, tmp_path / "f", "--report") == \
        f"--report {tmp_path / 'f'}: is a file, not a folder"
    assert refused(check_folder_output, tmp_path / "f" / "r", "--report") == \
        f"--report {tmp_path / 'f' / 'r'}: cannot create the folder ({tmp_path / 'f'} is a " \
        "file, not a folder)"


def test_a_folder_output_whose_report_file_is_a_folder_is_one_line(tmp_path):
    (tmp_path / "report.html").mkdir()
    assert refused(check_folder_output, tmp_path, "--out", ("report.html",)) == \
        f"--out {tmp_path / 'report.html'}: is a folder, not a file; use a file path"
