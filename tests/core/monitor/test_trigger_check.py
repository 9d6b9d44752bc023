"""The strobe's flash count beside the camera's exposure count: each frame its own flash."""

from dropwatch.monitor.trigger_check import Agreement, Counts, compare


def run(pairs):
    """The agreements of successive (flash_count, exposure_count) pairs, as the loop feeds them
    (the last pair with counts is what the next is compared with)."""
    last, out = None, []
    for flashes, exposures in pairs:
        verdict = compare(last, flashes, exposures)
        last = verdict.counts or last
        out.append(verdict.agreement)
    return out


OK, FIRST = Agreement.OK, Agreement.FIRST


def test_counts_that_move_together_agree_whatever_their_offset():
    assert run([(10, 1000), (11, 1001), (12, 1002), (14, 1004)]) == [FIRST, OK, OK, OK]


def test_a_missed_trigger_is_one_skipped_frame_then_they_agree_again():
    # flash 3 had no exposure: the next frame comes 2 flashes but 1 exposure later
    assert run([(1, 1), (2, 2), (4, 3), (5, 4)]) == [FIRST, OK, Agreement.SKIPPED, OK]


def test_an_extra_exposure_is_one_doubled_frame():
    assert run([(1, 1), (2, 2), (3, 4), (4, 5)]) == [FIRST, OK, Agreement.DOUBLED, OK]


def test_the_same_exposure_again_belongs_to_another_flash():
    assert run([(1, 7), (2, 8), (3, 8)]) == [FIRST, OK, Agreement.OTHER_FLASH]
    verdict = compare(Counts(2, 8), 3, 8)
    assert verdict.mismatch and (verdict.flashes, verdict.exposures) == (1, 0)


def test_a_reconnect_re_bases_instead_of_alarming_forever():
    # the strobe's controller resets (count back to 1) while the camera goes on; then the camera
    # restarts its frame ids
    pairs = [(40, 500), (41, 501), (1, 502), (2, 503), (3, 1), (4, 2)]
    assert run(pairs) == [FIRST, OK, Agreement.REBASED, OK, Agreement.REBASED, OK]


def test_no_counts_no_check():
    for flashes, exposures in ((None, 5), (5, None), (None, None)):
        verdict = compare(Counts(1, 1), flashes, exposures)
        assert verdict.agreement is Agreement.UNCHECKED and not verdict.mismatch
        assert verdict.counts is None  # the last pair is kept for the next frame
    # unchecked frames between: the deltas span them
    assert run([(1, 1), (None, 2), (3, 3)]) == [FIRST, Agreement.UNCHECKED, OK]
    assert run([(1, 1), (None, 2), (4, 3)]) == [FIRST, Agreement.UNCHECKED, Agreement.SKIPPED]
