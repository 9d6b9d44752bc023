"""Named points where a test may kill dropwatch, to measure what a crash there leaves.

``DROPWATCH_FAILPOINTS=correction.before_send`` (comma-separated; ``name@3`` for the third time
it is reached) makes :func:`reach` send this process SIGKILL at that point: no clean-up runs,
exactly as a power cut or the OOM killer would leave it. Unset, a point costs one set lookup.
"""

from __future__ import annotations

import os
import signal
from collections import Counter

POINTS = ("correction.before_send", "correction.after_apply", "correction.before_remove")


def _parse(text: str) -> dict[str, int]:
    armed = {}
    for item in filter(None, (part.strip() for part in text.split(","))):
        name, _, nth = item.partition("@")
        if name not in POINTS:
            raise ValueError(f"DROPWATCH_FAILPOINTS: {name!r} is not a failpoint; known: "
                             f"{', '.join(POINTS)}")
        armed[name] = int(nth) if nth else 1
    return armed


_ARMED = _parse(os.environ.get("DROPWATCH_FAILPOINTS", ""))
_hits: Counter = Counter()


def reach(name: str) -> None:
    """Die here if the environment armed ``name`` and this is its n-th time."""
    if name in _ARMED:
        _hits[name] += 1
        if _hits[name] == _ARMED[name]:
            os.kill(os.getpid(), signal.SIGKILL)
