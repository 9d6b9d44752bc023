"""The clamps every correction target obeys, planned by the core: never a step above
max_step_um, never a running total beyond max_offset_um of the base, the drive alike."""

import random

import pytest

from dropwatch.process.correction_limits import clamp_step, correction_numbers
from dropwatch.types import CorrectionSpec

SPEC = CorrectionSpec(mode="absolute", head=True, drive=True, max_step_um=5.0,
                      max_offset_um=12.0, max_drive_step_V=0.5, max_drive_offset_V=2.0)


def test_a_random_stream_never_exceeds_the_step_nor_the_total():
    rng = random.Random(7)
    total, drive, cut = [0.0, 0.0, 0.0], 0.0, 0
    for _ in range(2000):
        plan = clamp_step(SPEC, total, drive, [rng.uniform(-40, 40) for _ in range(3)],
                          rng.uniform(-3, 3))
        assert max(abs(d) for d in plan.step_um) <= 5.0 + 1e-9
        assert abs(plan.d_drive_V) <= 0.5 + 1e-12
        total = [t + d for t, d in zip(total, plan.step_um)]
        drive += plan.d_drive_V
        assert max(abs(t) for t in total) <= 12.0 + 1e-9 and abs(drive) <= 2.0 + 1e-12
        cut += plan.clamped
    assert cut > 1000  # the stream asked for far more: most steps were cut, and said so


def test_a_step_within_the_limits_passes_unchanged_and_a_cut_one_says_which_limit():
    plan = clamp_step(SPEC, (0.0, 0.0, 0.0), 0.0, (1.5, -2.0, 0.0), 0.25)
    assert plan.step_um == (1.5, -2.0, 0.0) and plan.d_drive_V == 0.25 and not plan.clamped
    plan = clamp_step(SPEC, (10.0, 0.0, 0.0), 0.0, (4.0, 0.0, 0.0), 0.0)
    assert plan.step_um[0] == pytest.approx(2.0) and plan.clamped
    assert "x to +2.000 µm" in plan.why and "max_offset_um 12" in plan.why
    assert clamp_step(SPEC, (12.0, 0.0, 0.0), 0.0, (3.0, 0.0, 0.0), 0.0).nothing


def test_a_part_the_target_cannot_send_is_planned_as_zero_so_it_is_never_counted():
    head_only = CorrectionSpec(mode="absolute", head=True, drive=False)
    plan = clamp_step(head_only, (0.0, 0.0, 0.0), 0.0, (1.0, 0.0, 0.0), 0.3)
    assert plan.step_um == (1.0, 0.0, 0.0) and plan.d_drive_V == 0.0
    assert clamp_step(head_only, (0, 0, 0), 0.0, (0, 0, 0), 0.3).nothing


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), "1.0", True, None])
def test_a_correction_whose_numbers_are_not_finite_is_named(bad):
    with pytest.raises(ValueError, match="dx_um"):
        correction_numbers({"dx_um": bad})


def test_a_total_already_beyond_the_bound_comes_back_by_steps_and_never_moves_unasked():
    # the printer's own offset, read back, may lie outside ±max_offset_um of the base
    plan = clamp_step(SPEC, (-200.0, 0.0, -150.0), 0.0, (1.0, 0.5, 0.0), 0.0)
    assert plan.step_um == (1.0, 0.5, 0.0)  # not (+100, 0.5, +50): no unasked jump
    assert clamp_step(SPEC, (-200.0, 0.0, 0.0), 0.0, (-1.0, 0.0, 0.0), 0.0).nothing
    assert clamp_step(SPEC, (0, 0, 0), 3.0, (0, 0, 0), -0.4).d_drive_V == pytest.approx(-0.4)
