"""The replay stage, strobe and camera, built through the real plugin host."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dropwatch import RigContext
from dropwatch.plugin_host import build_registry, make_plugin_manager
from dropwatch.storage.datasets import FrameError, Row, write_dataset, write_image
from dropwatch.types import Polarity, ViewRect

VIEWS = (ViewRect("real", 0, 0, 8, 6), ViewRect("mirror", 8, 0, 8, 6))
A, B = (0.0, 0.0, 0.0), (100.0, -50.0, 25.5)


@pytest.fixture
def folder(tmp_path):
    """Frames whose pixel value is their row index: two at A (400 µs), one at A (700 µs), one at
    B with no delay, and one without a position; plus a file that is no image."""
    rows = [Row(0, "0.png", A, 400.0), Row(0, "1.png", A, 400.0), Row(0, "2.png", A, 700.0),
            Row(0, "3.png", B, math.nan), Row(0, "4.png", None, 400.0),
            Row(0, "junk.png", None, 400.0)]
    for i, row in enumerate(rows[:5]):
        write_image(tmp_path, row.image, np.full((6, 16), i, np.uint8))
    (tmp_path / "junk.png").write_bytes(b"no image here")
    write_dataset(tmp_path, rows, polarity=Polarity.DARK, views=VIEWS)
    return tmp_path


def build(folder, relative=False):
    registry = build_registry(make_plugin_manager())
    context = RigContext(polarity=Polarity.DARK, views=VIEWS,
                         config_dir=folder.parent if relative else folder)
    path = folder.name if relative else str(folder)
    objs = []
    for role, settings in (("stage", {"dataset": path}), ("strobe", {}), ("camera", {})):
        reg = registry.get(role, "replay")
        objs.append(reg.factory(reg.settings.model_validate(settings), context))
    return (*objs, context)


def values(camera, n):
    return [int(camera.grab(1.0).image[0, 0]) for _ in range(n)]


def test_never_moved_gives_manifest_order_and_names_bad_files(folder):
    stage, strobe, camera, context = build(folder)
    assert context.shared["replay.dataset"].folder == folder
    assert values(camera, 5) == [0, 1, 2, 3, 4]
    with pytest.raises(Exception, match="junk.png: corrupt image"):
        camera.grab(1.0)
    assert values(camera, 1) == [0]  # cycles, and the bad frame did not stall the cursor


def test_frames_at_the_stage_position_and_strobe_delay_cycle(folder):
    stage, strobe, camera, _ = build(folder, relative=True)
    stage.move_to(*A)
    assert stage.position_um() == A
    strobe.set_timing(400.0, 2.0)
    strobe.fire()
    assert values(camera, 3) == [0, 1, 0]
    strobe.set_timing(700.0, 2.0)
    frame = camera.grab(1.0)
    assert frame.image[0, 0] == 2 and frame.delay_us == 700.0 and frame.stage_um == A
    assert frame.source == "2.png" and not frame.image.flags.writeable
    stage.move_to(*B)  # its frame has no delay: it matches any
    assert values(camera, 2) == [3, 3]
    stage.move_to(1.0, 2.0, 3.0)
    with pytest.raises(LookupError, match="no frame recorded at stage position"):
        camera.grab(1.0)


def test_frame_smaller_than_the_views_is_rejected(folder):
    write_image(folder, "0.png", np.zeros((6, 10), np.uint8))
    _, _, camera, _ = build(folder)
    with pytest.raises(ValueError, match="0.png: frame is 10×6 px but view mirror"):
        camera.grab(1.0)


def test_a_frame_whose_symlink_leads_out_after_loading_costs_that_frame(tmp_path):
    """Checked again when the frame is read: the replay camera gives a FrameError for it and
    goes on with the next frame."""
    folder = tmp_path / "ds"
    write_image(folder, "pool/a.png", np.full((6, 16), 1, np.uint8))
    write_image(folder, "b.png", np.full((6, 16), 2, np.uint8))
    (folder / "a.png").symlink_to("pool/a.png")
    write_dataset(folder, [Row(0, "a.png", None, 400.0), Row(0, "b.png", None, 400.0)],
                  polarity=Polarity.DARK, views=VIEWS)
    stage, strobe, camera, _ = build(folder)
    assert values(camera, 2) == [1, 2]
    (folder / "a.png").unlink()
    (folder / "a.png").symlink_to("/etc/passwd")
    with pytest.raises(FrameError, match=r"a\.png: leads to /etc/passwd, outside the dataset "
                                         r"folder "):
        camera.grab(1.0)
    assert int(camera.grab(1.0).image[0, 0]) == 2
