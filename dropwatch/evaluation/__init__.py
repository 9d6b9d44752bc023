"""`dropwatch evaluate`: the paper's evaluation (§4) as one report, section by section.

Each section is a function ``run(ctx: EvalContext) -> Section`` in a module of this package,
listed in :data:`SECTIONS`. It measures on the rig ``ctx`` builds (simulated, recorded or real),
through the same plugins, procedures and geometry as the live loop, and returns its figures
(JSON-able numbers, every one measured), tables and matplotlib figures;
:mod:`dropwatch.storage.report_files` writes them as ``report.json``, PNG files and a
self-contained ``report.html``. What belongs here: the sections, what they share (the context,
the methods measured, the oracle floor, the gauge R&R arithmetic in :mod:`.anova`, what a
simulated rig can do in :mod:`.rig_variants`), and their runs on worker processes; the report
from a recorded dataset is the :mod:`.dataset` subpackage.

May import: every room below it (contracts, geometry, storage, process, monitor, offline).
Nothing from ``cli``.
"""

from dropwatch.evaluation.context import EvalContext
from dropwatch.storage.report_files import Section, Table

__all__ = ["EvalContext", "Section", "Table"]
