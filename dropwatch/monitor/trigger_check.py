"""Whether each frame is the flash it was grabbed for: the strobe's count of its flashes set
beside the camera's count of its exposures (``Frame.exposure_count``, a GenICam frame id).

One trigger makes one flash and one exposure, so between two frames both counts move by the
same amount, whatever their offset (which the first pair sets: the two devices were started
apart). When they do not, the frame in hand is suspect:

- fewer exposures than flashes (``skipped``): a flash the camera did not expose, a missed
  trigger; the frame may be an older one;
- more exposures than flashes (``doubled``): an exposure with no flash of its own (a double or
  noisy trigger); the frame may be that extra one;
- no new exposure at all (``other_flash``): the camera gave an exposure already seen.

Each verdict re-bases the offset on the pair in hand, so one missed trigger is one suspect
frame, not every frame after it. A count that goes back (the strobe's controller resets when
its port reopens; a camera restarts its frame ids) re-bases silently: a reconnect is not a
mismatch. Pure: the loop keeps the last pair and raises the event.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass


class Agreement(str, enum.Enum):
    UNCHECKED = "unchecked"  # the strobe or the camera keeps no count
    FIRST = "first"  # the first pair: sets the offset
    OK = "ok"
    REBASED = "rebased"  # a count went back (a reconnect): new offset, nothing to compare
    SKIPPED = "skipped"  # fewer exposures than flashes since the last frame
    DOUBLED = "doubled"  # more exposures than flashes since the last frame
    OTHER_FLASH = "other_flash"  # the same exposure count as the last frame


MISMATCHES = frozenset({Agreement.SKIPPED, Agreement.DOUBLED, Agreement.OTHER_FLASH})


@dataclass(frozen=True)
class Counts:
    """One frame's pair: the strobe's flashes so far and the frame's exposure count."""

    flash_count: int
    exposure_count: int


@dataclass(frozen=True)
class Verdict:
    agreement: Agreement
    flashes: int = 0  # flashes since the last pair
    exposures: int = 0  # exposures since the last pair
    counts: Counts | None = None  # the pair to compare the next frame with (None: keep the last)

    @property
    def mismatch(self) -> bool:
        """The frame is not, or may not be, the flash it was grabbed for."""
        return self.agreement in MISMATCHES

    def describe(self) -> str:
        return {Agreement.SKIPPED: "a flash the camera did not expose (missed trigger)",
                Agreement.DOUBLED: "an exposure without a flash of its own (extra trigger)",
                Agreement.OTHER_FLASH: "no new exposure since the last frame (a stale frame)",
                }.get(self.agreement, self.agreement.value)


def compare(last: Counts | None, flash_count: int | None,
            exposure_count: int | None) -> Verdict:
    """The verdict on a frame whose pair is (``flash_count``, ``exposure_count``), given the
    ``last`` frame's pair (None: no frame compared yet)."""
    if flash_count is None or exposure_count is None:
        return Verdict(Agreement.UNCHECKED)
    now = Counts(int(flash_count), int(exposure_count))
    if last is None:
        return Verdict(Agreement.FIRST, counts=now)
    flashes = now.flash_count - last.flash_count
    exposures = now.exposure_count - last.exposure_count
    if flashes < 0 or exposures < 0:
        agreement = Agreement.REBASED
    elif exposures == flashes and flashes > 0:
        agreement = Agreement.OK
    elif exposures == 0:
        agreement = Agreement.OTHER_FLASH
    elif exposures > flashes:
        agreement = Agreement.DOUBLED
    else:
        agreement = Agreement.SKIPPED
    return Verdict(agreement, flashes, exposures, now)
