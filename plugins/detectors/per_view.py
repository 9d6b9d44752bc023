"""What every detector of this package does around its per-view work."""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np

from dropwatch.api import DetectStatus, Polarity, ViewRect, ViewResult


def detect_each_view(detect_view: Callable[[np.ndarray, ViewRect, Polarity], ViewResult],
                     image: np.ndarray, views: Sequence[ViewRect], polarity: Polarity,
                     name: str) -> list[ViewResult]:
    """One result per view; a view whose processing raises gets status ``error`` with the
    reason, because a detector reports and never raises."""
    results = []
    for view in views:
        try:
            results.append(detect_view(image, view, polarity))
        except Exception as exc:  # noqa: BLE001
            results.append(ViewResult(view.name, DetectStatus.ERROR,
                                      message=f"{name} detector failed: "
                                              f"{type(exc).__name__}: {exc}"))
    return results
