"""The recorded-dataset format: reading, validating and writing a dataset folder, and frames."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from dropwatch.storage.datasets import (DatasetError, FrameError, RecordedRig, Row, load_dataset,
                                        read_image, views_fingerprint, write_dataset, write_image)
from dropwatch.types import Polarity, ViewRect

VIEWS = (ViewRect("real", 0, 0, 32, 48), ViewRect("mirror", 32, 0, 32, 48))
HEADER = "image,x_um,y_um,z_um,delay_us\n"
SPEC = "polarity: dark\nviews: {real: [0, 0, 32, 48], mirror: [32, 0, 32, 48]}\n"


def make(folder, manifest: str, spec: str = SPEC):
    folder.mkdir(exist_ok=True)
    (folder / "manifest.csv").write_text(manifest)
    (folder / "dataset.yaml").write_text(spec)
    return folder


def error_of(folder) -> str:
    with pytest.raises(DatasetError) as info:
        load_dataset(folder)
    message = str(info.value)
    assert "\n" not in message
    return message


def test_round_trip_keeps_positions_exactly_and_extra_columns(tmp_path):
    rows = [Row(2, "a.png", (1 / 3, -200.0, 1e-7), 400.0, {"kind": "cube"}),
            Row(3, "b.png", None, math.nan, {"kind": "monitor"})]
    rig = RecordedRig(name="sim", fingerprint="abc")
    write_dataset(tmp_path, rows, polarity=Polarity.BRIGHT, views=VIEWS, extra_columns=["kind"],
                  rig=rig, meta={"seed": 3})
    ds = load_dataset(tmp_path)
    assert ds.polarity is Polarity.BRIGHT
    assert ds.views == VIEWS and ds.stereo
    assert ds.rows[0].stage_um == (1 / 3, -200.0, 1e-7)  # bit-exact: positions group by equality
    assert ds.rows[0].delay_us == 400.0 and ds.rows[0].extra == {"kind": "cube"}
    assert ds.rows[1].stage_um is None and math.isnan(ds.rows[1].delay_us)
    assert ds.columns == ("image", "x_um", "y_um", "z_um", "delay_us", "kind")
    assert ds.spec.meta == {"seed": 3}
    assert ds.accepted_fingerprints() == {views_fingerprint(VIEWS), "abc"}
    assert [r.image for r in ds.positioned_rows()] == ["a.png"]


def test_missing_image_file_is_not_a_load_error(tmp_path):
    ds = load_dataset(make(tmp_path, HEADER + "nowhere.png,1,2,3,400\n"))
    with pytest.raises(FrameError, match="nowhere.png: file not found"):
        read_image(ds.image_path(ds.rows[0]))


def test_extra_columns_in_any_order_blank_lines_and_bom(tmp_path):
    text = "\ufeffnote,delay_us,image,z_um,y_um,x_um\nhi,400,a.png,3,2,1\n\n"
    ds = load_dataset(make(tmp_path, text))
    assert ds.rows[0].stage_um == (1.0, 2.0, 3.0) and ds.rows[0].extra == {"note": "hi"}


@pytest.mark.parametrize("line, expected", [
    ("a.png,abc,2,3,400", "row 3: x_um 'abc' is not a number"),
    ("a.png,1,2,3,soon", "row 3: delay_us 'soon' is not a number"),
    ("a.png,nan,2,3,400", "row 3: x_um 'nan' is not a finite number"),
    ("a.png,1,,3,400", "row 3: y_um blank but x_um, z_um given"),
    ("a.png,1,2,3", "row 3: has 4 fields, the header has 5"),
    (",1,2,3,400", "row 3: image is empty"),
    ("../escape.png,1,2,3,400", "must be a file inside the dataset folder"),
    # found by the fuzz test at 20x: a NUL made os.path.realpath raise (a traceback)
    ("a\x00.png,1,2,3,400", "row 3: image 'a\\x00.png' holds a control character"),
])
def test_manifest_errors_name_file_row_and_column(tmp_path, line, expected):
    message = error_of(make(tmp_path, HEADER + "ok.png,0,0,0,400\n" + line + "\n"))
    assert "manifest.csv" in message and expected in message


@pytest.mark.parametrize("text, expected", [
    ("", "empty"),
    ("image,x_um,y_um,z_um\n", "row 1: missing column(s) delay_us"),
    (HEADER, "lists no frames"),
    ("image,x_um,y_um,z_um,delay_us,x_um\n", "x_um appear more than once"),
])
def test_manifest_header_errors(tmp_path, text, expected):
    assert expected in error_of(make(tmp_path, text))


@pytest.mark.parametrize("spec, expected", [
    ("polarity: purple\nviews: {real: [0,0,1,1], mirror: [1,0,1,1]}\n",
     "polarity: 'purple' is not a valid choice; valid choices: dark, bright"),
    ("views: {real: [0,0,1,1], mirror: [1,0,1,1]}\n", "polarity: missing"),
    ("polarity: dark\nviews: {real: [0,0,1,1], mirror: [1,0,1,1]}\npolarty: x\n",
     "polarty: unknown key"),
    ("polarity: dark\nviews: {real: [0,0,1,1], mirror: [1,0,1,1], third: [2,0,1,1]}\n",
     "needs the views 'real' and 'mirror', or a single view"),
    ("polarity: dark\nviews: {real: [0,0,0,1], mirror: [1,0,1,1]}\n", "must have x, y >= 0"),
    ("polarity: dark\nviews: [1, 2\n", "is not valid YAML"),
    ("- just a list\n", "must be a mapping"),
])
def test_dataset_yaml_errors_name_the_key(tmp_path, spec, expected):
    message = error_of(make(tmp_path, HEADER + "a.png,1,2,3,400\n", spec))
    assert "dataset.yaml" in message and expected in message


def test_missing_files_and_folder(tmp_path):
    assert "no such directory" in error_of(tmp_path / "nope")
    (tmp_path / "dataset.yaml").write_text(SPEC)
    assert "manifest.csv: not found" in error_of(tmp_path)


def test_single_view_dataset_loads_but_is_not_stereo(tmp_path):
    ds = load_dataset(make(tmp_path, HEADER + "a.png,,,,\n",
                           "polarity: bright\nviews: {main: [0, 0, 64, 48]}\n"))
    assert not ds.stereo and [v.name for v in ds.views] == ["main"]
    with pytest.raises(DatasetError, match="measure needs the views 'real' and 'mirror'"):
        ds.require_stereo("measure")


def test_views_fingerprint_depends_on_every_rectangle():
    moved = (VIEWS[0], ViewRect("mirror", 32, 0, 32, 47))
    assert views_fingerprint(VIEWS) == views_fingerprint(tuple(VIEWS))
    assert views_fingerprint(VIEWS) != views_fingerprint(moved)


def test_read_image_accepts_8_and_16_bit_png_and_tiff(tmp_path):
    for name, dtype in (("a.png", np.uint8), ("b.png", np.uint16), ("c.tiff", np.uint16)):
        image = (np.arange(48 * 64).reshape(48, 64) % 250).astype(dtype) * (200 if dtype ==
                                                                              np.uint16 else 1)
        write_image(tmp_path, name, image)
        back = read_image(tmp_path / name)
        assert back.dtype == dtype and np.array_equal(back, image)
        assert not back.flags.writeable


def test_read_image_rejects_truncated_garbage_empty_and_float(tmp_path):
    write_image(tmp_path, "good.png", np.full((48, 64), 100, np.uint8))
    data = (tmp_path / "good.png").read_bytes()
    (tmp_path / "cut.png").write_bytes(data[: len(data) // 2])
    (tmp_path / "junk.png").write_bytes(b"not an image at all")
    (tmp_path / "empty.png").write_bytes(b"")
    cv2.imwrite(str(tmp_path / "float.tiff"), np.zeros((48, 64), np.float32))
    for name, expected in (("cut.png", "truncated PNG"),
                           ("junk.png", "not a PNG, JPEG, TIFF or BMP file"),
                           ("empty.png", "empty file"), ("float.tiff", "8- or 16-bit")):
        with pytest.raises(FrameError) as info:
            read_image(tmp_path / name)
        assert name in str(info.value) and expected in str(info.value)
