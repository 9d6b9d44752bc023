"""Drop formation over delays (issue 16): a satellite closing on the main droplet merges before
landing only when its gap shuts within the main droplet's flight; the break-off lies midway
between the last attached and the first detached delay."""

from __future__ import annotations

import math

import pytest

from dropwatch.sizing.formation import Formation, Satellite
from dropwatch.process.formation_timing import closing_rate_m_s, detect_break_off, predict_merges

MAIN_D_UM, SAT_D_UM = 60.0, 15.0
TOUCH_UM = (MAIN_D_UM + SAT_D_UM) / 2


def formation(*behind_um: float) -> Formation:
    sats = tuple(Satellite((0.0, 0.0, 0.0), 1.77, 0.03, b, SAT_D_UM, SAT_D_UM, {}, 0.0)
                 for b in behind_um)
    return Formation(satellites=sats, satellite_volume_pl=1.77 * len(sats))


def merges(gap_first_um, gap_second_um, substrate_z_um=-1000.0):
    # the main droplet at 1 m/s straight down, at 400 and 700 µs: 300 µs of flight left
    return predict_merges(formation(gap_first_um), formation(gap_second_um), 400.0, 700.0,
                          (0.0, 0.0, -400.0), (0.0, 0.0, -700.0), substrate_z_um,
                          main_diameter_um=MAIN_D_UM)[0]


def test_a_satellite_closing_fast_merges_before_landing():
    m = merges(80.0, 50.0)  # closes 30 µm in 300 µs: 0.1 µm/µs, 12.5 µm left to touch
    assert m.closing_um_per_us == pytest.approx(0.1)
    assert closing_rate_m_s(m) == pytest.approx(0.1)
    assert m.time_to_merge_us == pytest.approx((50.0 - TOUCH_UM) / 0.1)
    assert m.flight_us == pytest.approx(300.0, rel=2e-3)  # gravity shortens it a little
    assert m.merges_before_landing


def test_a_satellite_closing_slowly_lands_apart():
    m = merges(80.0, 65.0)  # 0.05 µm/µs: 550 µs to touch, 300 µs to land
    assert m.time_to_merge_us == pytest.approx((65.0 - TOUCH_UM) / 0.05)
    assert not m.merges_before_landing
    # the same satellite with a farther substrate (800 µs of flight) does merge
    assert merges(80.0, 65.0, substrate_z_um=-1500.0).merges_before_landing


def test_a_satellite_falling_behind_never_merges():
    m = merges(80.0, 95.0)
    assert m.closing_um_per_us < 0 and math.isinf(m.time_to_merge_us)
    assert not m.merges_before_landing


def test_satellites_are_matched_nearest_first_and_only_those_seen_twice():
    out = predict_merges(formation(160.0, 80.0), formation(70.0), 400.0, 700.0,
                         (0.0, 0.0, -400.0), (0.0, 0.0, -700.0), -1000.0)
    assert len(out) == 1 and out[0].gap_um == 70.0
    with pytest.raises(ValueError, match="must come after"):
        predict_merges(formation(80.0), formation(70.0), 700.0, 400.0, (0, 0, -700),
                       (0, 0, -400), -1000.0)


def test_break_off_is_midway_between_the_last_attached_and_first_detached_delay():
    b = detect_break_off([10, 20, 30, 40, 50], [True, True, None, False, False])
    assert (b.break_off_us, b.uncertainty_us, b.why) == (30.0, 10.0, "")
    b = detect_break_off([10, 20, 30], [True, False, False])
    assert (b.break_off_us, b.uncertainty_us) == (15.0, 5.0)


def test_break_off_outside_the_delays_says_which_side():
    early = detect_break_off([10, 20], [False, False])
    assert math.isnan(early.break_off_us) and "before" in early.why
    late = detect_break_off([10, 20], [True, True])
    assert math.isnan(late.break_off_us) and "after it" in late.why
    assert "no delay" in detect_break_off([10], [None]).why
    with pytest.raises(ValueError, match="increase"):
        detect_break_off([20, 10], [True, False])
