"""The report from a recorded dataset (``dropwatch evaluate --dataset DIR``) instead of a rig.

How the parts fit:

- :mod:`.plan` decides which manifest rows feed what (calibration cube, accuracy grid, repeated
  frames for the detectors and timing) and reads ``truth.csv``;
- :mod:`.source` is the dataset as the report's rig: :class:`DatasetSource` (set as
  ``EvalContext.dataset``) opens replay rigs over some of its rows, calibrates from the cube
  rows, and reads, detects and locates frames as ``dropwatch measure`` does;
- :mod:`.sections` measures each section from those frames and hands the numbers to the live
  section's own builder (``accuracy.build_section``, ``detectors.build_section``,
  ``timing.cost_table`` …); sections that need the rig itself (drive voltages, fresh
  calibrations, the simulator's optics or light) are returned as unavailable with the reason.

:func:`dropwatch.evaluation.sections.run_section` comes here when the context has a dataset.
"""

from dropwatch.evaluation.dataset.plan import (RowPlan, plan_rows, read_truth, rows_summary,
                                               steady_rows)
from dropwatch.evaluation.dataset.sections import UNAVAILABLE, run_section
from dropwatch.evaluation.dataset.source import DatasetSource

__all__ = ["DatasetSource", "RowPlan", "UNAVAILABLE", "plan_rows", "read_truth", "rows_summary",
           "run_section", "steady_rows"]
