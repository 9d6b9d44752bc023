"""ViewResult keeps the frozen dataclass's behaviour with its one-write constructor."""

import dataclasses
import math

import pytest

from dropwatch.types import DetectStatus, ViewResult


def test_view_result_is_a_frozen_dataclass_with_its_defaults():
    r = ViewResult("real", DetectStatus.OK, 1.5, 2.5)
    assert math.isnan(r.diameter_px) and r.satellites == 0 and r.message == ""
    assert r == ViewResult("real", DetectStatus.OK, 1.5, 2.5)
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.u_px = 3.0
    moved = dataclasses.replace(r, u_px=3.0, message="moved")
    assert (moved.u_px, moved.v_px, moved.message) == (3.0, 2.5, "moved")
    assert [f.name for f in dataclasses.fields(ViewResult)][:3] == ["view", "status", "u_px"]
    assert ViewResult(view="mirror", status=DetectStatus.NONE, sigma_px=0.1).sigma_px == 0.1
