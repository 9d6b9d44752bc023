"""Frames that cannot be read, through ``dropwatch detect`` (issue 15 items 4 and 7): a frame that
declares too large an image, a folder and a symlink loop each cost their own frame, with the
reason in its row; the frames among them are detected; a symlink out of the folder is refused
when the dataset is loaded, naming the row."""

from __future__ import annotations

import numpy as np

from dropwatch.storage.datasets import Row, write_dataset, write_image
from dropwatch.types import Polarity, ViewRect

from cli_helpers import read_csv, run
from image_bombs import declaring_png

VIEWS = (ViewRect("real", 0, 0, 32, 24), ViewRect("mirror", 32, 0, 32, 24))


def test_unreadable_frames_each_cost_their_frame_and_say_why(tmp_path, capsys):
    folder = tmp_path / "ds"
    for name in ("a.png", "b.png"):
        write_image(folder, name, np.full((24, 64), 200, np.uint8))
    declaring_png(folder / "huge.png", 16000, 16000, 16, 6)  # 2 GB decoded
    (folder / "dir.png").mkdir()
    (folder / "loop.png").symlink_to("loop.png")
    names = ["a.png", "huge.png", "dir.png", "loop.png", "b.png"]
    write_dataset(folder, [Row(0, n, None, 400.0) for n in names], polarity=Polarity.DARK,
                  views=VIEWS)
    code, out, err = run(capsys, "detect", "--dataset", folder, "--out", tmp_path / "d.csv")
    assert code == 0, err
    rows = {}
    for r in read_csv(tmp_path / "d.csv"):
        rows.setdefault(r["image"], set()).add((r["status"], r["message"]))
    assert set(rows) == set(names)
    for name, why in (("huge.png", "PNG declares 16000×16000 px, 4 channels of 16 bits: 2048 MB "
                                   "decoded, over the 256 MB limit (DROPWATCH_MAX_FRAME_MB)"),
                      ("dir.png", "dir.png: is a folder, not a file"),
                      ("loop.png", "loop.png: is a symlink loop")):
        ((status, message),) = rows[name]
        assert status == "no_frame" and why in message, (name, message)
    assert all(s != "no_frame" for name in ("a.png", "b.png") for s, _ in rows[name])


def test_a_dataset_with_a_row_through_a_symlink_out_of_it_is_one_line(tmp_path, capsys):
    folder = tmp_path / "ds"
    write_dataset(folder, [Row(0, "root/etc/passwd", None, 400.0)], polarity=Polarity.DARK,
                  views=VIEWS)
    (folder / "root").symlink_to("/")
    code, _, err = run(capsys, "detect", "--dataset", folder, "--out", tmp_path / "d.csv")
    assert code == 2 and err == (
        f"dropwatch: error: {folder / 'manifest.csv'} row 2: image 'root/etc/passwd' leads "
        f"through a symlink to /etc/passwd, outside the dataset folder {folder}; frames must be "
        "files inside it\n")
    assert not (tmp_path / "d.csv").exists()
