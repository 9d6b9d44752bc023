"""Where a dataset's frames are (issue 15 items 5 and 7): a symlink cannot lead a manifest row
out of the dataset folder, and a frame that is not a file is named for what it is (a folder, a
symlink loop, a broken link, a FIFO), not "file not found"."""

from __future__ import annotations

import os

import numpy as np
import pytest

from dropwatch.storage.datasets import (DatasetError, FrameError, Row, load_dataset, read_image,
                                        write_dataset, write_image)
from dropwatch.types import Polarity, ViewRect

VIEWS = (ViewRect("real", 0, 0, 8, 6), ViewRect("mirror", 8, 0, 8, 6))


def dataset(folder, *images: str):
    """A dataset folder listing ``images`` (written by the caller), one row each."""
    write_dataset(folder, [Row(0, name, None, 400.0) for name in images],
                  polarity=Polarity.DARK, views=VIEWS)
    return folder


def frame(folder, name: str, value: int = 7) -> None:
    write_image(folder, name, np.full((6, 16), value, np.uint8))


def test_a_row_through_a_symlink_to_the_root_is_refused_naming_the_row(tmp_path):
    folder = dataset(tmp_path / "ds", "a.png", "root/etc/passwd")
    frame(folder, "a.png")
    (folder / "root").symlink_to("/")
    with pytest.raises(DatasetError) as info:
        load_dataset(folder)
    assert str(info.value) == (
        f"{folder / 'manifest.csv'} row 3: image 'root/etc/passwd' leads through a symlink to "
        f"/etc/passwd, outside the dataset folder {folder}; frames must be files inside it")


def test_a_frame_that_is_a_symlink_out_of_the_folder_is_refused(tmp_path):
    (tmp_path / "elsewhere.png").write_bytes(b"")
    folder = dataset(tmp_path / "ds", "f.png")
    (folder / "f.png").symlink_to(tmp_path / "elsewhere.png")
    with pytest.raises(DatasetError, match=r"row 2: image 'f.png' leads through a symlink to "):
        load_dataset(folder)


def test_symlinks_that_stay_inside_the_folder_and_a_linked_folder_are_followed(tmp_path):
    real = dataset(tmp_path / "real", "frames/a.png", "b.png")
    frame(real, "pool/a.png", 3)
    (real / "frames").symlink_to("pool")
    frame(real, "b.png", 5)
    (tmp_path / "linked").symlink_to(real)  # the dataset folder itself given through a link
    ds = load_dataset(tmp_path / "linked")
    assert [int(read_image(ds.image_path(r))[0, 0]) for r in ds.rows] == [3, 5]


def test_a_frame_that_is_a_folder_is_named_a_folder(tmp_path):
    (tmp_path / "f.png").mkdir()
    with pytest.raises(FrameError) as info:
        read_image(tmp_path / "f.png")
    assert str(info.value) == f"{tmp_path / 'f.png'}: is a folder, not a file"


def test_a_frame_that_is_a_symlink_loop_is_named_a_loop(tmp_path):
    (tmp_path / "f.png").symlink_to("g.png")
    (tmp_path / "g.png").symlink_to("f.png")
    with pytest.raises(FrameError) as info:
        read_image(tmp_path / "f.png")
    assert str(info.value) == f"{tmp_path / 'f.png'}: is a symlink loop"


def test_a_frame_in_a_looping_folder_loads_and_is_named_a_loop(tmp_path):
    folder = dataset(tmp_path / "ds", "loop/f.png")
    (folder / "loop").symlink_to("loop")
    ds = load_dataset(folder)
    with pytest.raises(FrameError, match=r"loop/f\.png: is a symlink loop$"):
        read_image(ds.image_path(ds.rows[0]))


def test_a_broken_symlink_and_a_missing_file_are_told_apart(tmp_path):
    (tmp_path / "f.png").symlink_to("gone.png")
    with pytest.raises(FrameError) as info:
        read_image(tmp_path / "f.png")
    assert str(info.value) == f"{tmp_path / 'f.png'}: is a broken symlink (to 'gone.png')"
    with pytest.raises(FrameError) as info:
        read_image(tmp_path / "g.png")
    assert str(info.value) == f"{tmp_path / 'g.png'}: file not found"


def test_a_frame_that_is_a_fifo_is_refused_without_opening_it(tmp_path):
    """Opening a FIFO for reading blocks until a writer comes: it must not be opened."""
    os.mkfifo(tmp_path / "f.png")
    with pytest.raises(FrameError) as info:
        read_image(tmp_path / "f.png")
    assert str(info.value) == f"{tmp_path / 'f.png'}: is a FIFO, not a regular file"
