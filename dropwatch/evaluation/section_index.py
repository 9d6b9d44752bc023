"""The report's sections, in the paper's order: key → module of this package. Each module has
``TITLE`` and ``run(ctx)``; a section is listed here once it exists and is tested."""

from __future__ import annotations

SECTIONS: dict[str, str] = {
    "resolution": "resolution",  # Fig. 9
    "accuracy": "accuracy",  # Fig. 10
    "detectors": "detectors",  # beyond the paper: repeatability against the Cramér–Rao bound
    "timing": "timing",  # Table 1, Fig. 11
    "velocity": "velocity",  # Fig. 12
    "size": "size",  # beyond the paper: issue 16, droplet volume against the truth
    "closed_loop": "closed_loop",  # beyond the paper: issue 6, landing error open vs closed loop
    "gauge_rr": "gauge_rr",  # Tables 2-4, Fig. 13
    "mirror": "mirror_angle",  # Fig. 8
    "illumination": "illumination",  # §4.5, working environment
    "calibration": "calibration_quality",
    "models": "models",  # beyond the paper: refinement, lens and mirror-constrained models
    "targets": "targets",  # beyond the paper: its method and ours against the physical limits
    "budget": "budget",  # beyond the paper: which error source dominates
}


def section_keys() -> list[str]:
    return list(SECTIONS)
