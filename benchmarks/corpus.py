"""What each detector says on each frame of the real-looking corpus, as the README's table.

    python benchmarks/corpus.py [--seed N]

A cell is the status, and for ``ok`` the distance from the main droplet's true centre; it is
marked ✗ where the detector failed the case (``ok`` farther than the corpus's tolerance, or on
another object; no ``ok`` where the droplet is measurable; ``ok`` where it is not).
``tests/plugins/detectors/test_corpus.py`` holds the detectors that pass every case to it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

if __package__ in (None, ""):  # run as a script: import the package from the checkout
    sys.path[0] = str(Path(__file__).resolve().parent.parent)

from dropwatch.api import Polarity  # noqa: E402
from dropwatch.plugin_host import build_registry, make_plugin_manager  # noqa: E402
from dropwatch_plugins.sim.shadowgraph_corpus import CASES, tolerance_px  # noqa: E402

DETECTORS = ("paper", "weighted", "fit", "fast", "hough")


def cell(case, res, truth, detector: str) -> tuple[str, bool]:
    """The table's cell and whether the detector passed the case."""
    if res.status.value != "ok":
        return res.status.value + ("" if not case.expect_ok else " ✗"), not case.expect_ok
    err = float(np.hypot(res.u_px - truth.centre_px[0], res.v_px - truth.centre_px[1]))
    good = case.expect_ok and err <= tolerance_px(detector)
    return f"ok {err:.2f} px" + ("" if good else " ✗"), good


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    registry = build_registry(make_plugin_manager())
    passed = dict.fromkeys(DETECTORS, 0)
    print("| case | " + " | ".join(f"`{n}`" for n in DETECTORS) + " |")
    print("|---|" + "---|" * len(DETECTORS))
    for case in CASES:
        image, truth = case.render(args.seed)
        cells = []
        for n in DETECTORS:
            reg = registry.get("detector", n)
            (res,) = reg.factory(reg.settings(), case.context()).detect(image, case.views(),
                                                                        Polarity.DARK)
            text, good = cell(case, res, truth, n)
            passed[n] += good
            cells.append(text)
        print(f"| {case.name} | " + " | ".join(cells) + " |")
    print("| **cases passed** | " + " | ".join(f"**{passed[n]} of {len(CASES)}**"
                                             for n in DETECTORS) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
