"""A head's layout (dropwatch.nozzles) and its fields of view (dropwatch.head.fields): every
nozzle where its row puts it, every nozzle in exactly one field, each field's nozzles within
its span and centred by the stage position, and the firing patterns fire_every apart."""

import numpy as np
import pytest

from dropwatch.config import HeadSection
from dropwatch.head.fields import field_of, plan_fields
from dropwatch.nozzles import HeadLayout, NozzleRow, parse_nozzle_id

ROWS = [NozzleRow("A", 10, 141.1, 45.0), NozzleRow("B", 7, 141.1, 45.0, (-550.0, 650.0, 0.0))]


def test_each_nozzle_sits_where_its_row_puts_it():
    layout = HeadLayout(ROWS)
    assert layout.ids[:3] == ("A1", "A2", "A3") and layout.ids[-1] == "B7" and len(layout) == 17
    d = np.array([np.cos(np.pi / 4), np.sin(np.pi / 4), 0.0])
    at = layout.positions_um((100.0, 0.0, -5.0), ["A1", "A4", "B2"])
    np.testing.assert_allclose(at, [[100.0, 0.0, -5.0], [100.0, 0.0, -5.0] + 3 * 141.1 * d,
                                    [-450.0, 650.0, -5.0] + 141.1 * d], atol=1e-9)
    assert parse_nozzle_id("B12") == ("B", 12) and layout.pitch_um() == pytest.approx(141.1)


@pytest.mark.parametrize("rows, says", [
    ([NozzleRow("A", 3, 100.0), NozzleRow("A", 2, 100.0)], "'A' is given to more than one row"),
    ([], "at least one nozzle row"),
])
def test_a_head_that_cannot_be_is_refused_naming_why(rows, says):
    with pytest.raises(ValueError, match=says):
        HeadLayout(rows)


@pytest.mark.parametrize("row, says", [
    (dict(name="A1", count=3, pitch_um=100.0), "must be letters"),
    (dict(name="A", count=0, pitch_um=100.0), "count must be ≥ 1"),
    (dict(name="A", count=3, pitch_um=0.0), "pitch_um must be > 0"),
])
def test_a_row_that_cannot_be_is_refused_naming_why(row, says):
    with pytest.raises(ValueError, match=says):
        NozzleRow(**row)


def test_an_unknown_nozzle_id_names_the_heads_rows():
    layout = HeadLayout(ROWS)
    with pytest.raises(KeyError, match=r"no nozzle 'A11' in the head \(rows A1…A10, B1…B7\)"):
        layout.index("A11")
    with pytest.raises(ValueError, match="is not a nozzle id"):
        parse_nozzle_id("A0")


def test_the_config_refuses_a_monitored_nozzle_the_head_does_not_have():
    rows = [{"name": "A", "count": 4, "pitch_um": 141.1}]
    assert HeadSection.model_validate({"rows": rows, "monitor_nozzles": ["A4"]}).layout().ids \
        == ("A1", "A2", "A3", "A4")
    with pytest.raises(ValueError, match="'A5' is not a nozzle of the head"):
        HeadSection.model_validate({"rows": rows, "monitor_nozzles": ["A5"]})


@pytest.mark.parametrize("fire_every", [1, 2, 3])
def test_fields_cover_every_nozzle_once_within_their_span_centred_by_the_stage(fire_every):
    layout = HeadLayout(ROWS)
    centre = np.array([10.0, -20.0, 0.0])
    fields = plan_fields(layout, span_um=500.0, centre_um=centre, fire_every=fire_every)
    ids = [n for f in fields for n in f.nozzles]
    assert sorted(ids) == sorted(layout.ids) and len(ids) == len(layout)
    assert [f.number for f in fields] == list(range(1, len(fields) + 1))
    for f in fields:
        assert {layout.nozzle(n).row for n in f.nozzles} == {f.row}
        at = layout.positions_um(f.reference_um, f.nozzles)
        assert np.linalg.norm(at[-1] - at[0]) <= 500.0 + 1e-9  # 4 nozzles at 141.1: 423 µm
        np.testing.assert_allclose(at.mean(axis=0), centre, atol=1e-9)
        fired = [n for p in f.patterns for n in p]
        assert sorted(fired) == sorted(f.nozzles)  # each nozzle of the field fires once
        for p in f.patterns:
            numbers = [parse_nozzle_id(n)[1] for n in p]
            assert all(b - a == fire_every for a, b in zip(numbers, numbers[1:]))
    assert [len(f.nozzles) for f in fields] == [4, 4, 2, 4, 3] and fields[0].name == "A1-4"


def test_the_field_of_some_nozzles_is_the_one_holding_them_all():
    fields = plan_fields(HeadLayout(ROWS), span_um=500.0, centre_um=(0, 0, 0))
    assert field_of(fields, ["A6", "A7"]).name == "A5-8"
    with pytest.raises(ValueError, match="not all in one field of view"):
        field_of(fields, ["A4", "A5"])
    with pytest.raises(ValueError, match="span must be > 0"):
        plan_fields(HeadLayout(ROWS), span_um=0.0, centre_um=(0, 0, 0))
