"""``dropwatch evaluate --jobs N``: the report's sections on worker processes.

Sections are independent units: each builds its own rigs from the config, and a simulated rig
built from a seeded config draws the same droplets and noise whichever process builds it and
whatever ran before it (the simulator seeds a fresh world per rig, from ``rig.seed``), so a
section measured in a worker gives the figures it gives in the serial run. The one thing they
share, the calibration of the config's own rig (:meth:`EvalContext.calibration`), is made once
here and handed to every worker, as the serial run makes it once and reuses it.

What stays in this process, one at a time:

- every section when the rig holds a device (a serial port, a camera, a network alarm): two
  processes cannot drive one stage, and a rig builds its alarms too;
- the sections in :data:`ALONE`, after the workers are done: they time steps on the wall clock,
  which another section on the other core would slow.
"""

from __future__ import annotations

import time
from concurrent.futures import FIRST_COMPLETED, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Callable

from dropwatch.config import Config
from dropwatch.evaluation.context import EvalContext
from dropwatch.evaluation.sections import run_section
from dropwatch.offline.measure_dataset_pooled import use_pool
from dropwatch.offline.worker_pool import WorkerCrashed, process_pool
from dropwatch.plugin_host import build_registry, make_plugin_manager
from dropwatch.storage.report_files import Section, png

ALONE = frozenset({"timing"})  # Table 1: ms per step, measured with nothing else running
# Wall time of each section in the full report on the embedded sim rig (s, measured on 2 cores):
# the longest are handed out first so the workers finish together. Unknown sections count 10 s.
COST_S = {"targets": 54, "closed_loop": 64, "detectors": 24, "accuracy": 20, "gauge_rr": 20,
          "budget": 10, "mirror": 8, "timing": 8, "illumination": 7, "models": 4,
          "resolution": 2, "velocity": 1, "size": 110, "calibration": 0.1}

NOTHING_TO_SHARE = "one job, or fewer than two sections to share out"
Done = Callable[[Section, float], None]  # (section, its seconds), as each one ends

_worker: dict = {}  # this worker process's EvalContext, set by _open_worker


def why_serial(ctx: EvalContext, jobs: int, keys: list[str]) -> str:
    """Why the sections must run in this process one at a time, or "" when workers may."""
    if jobs < 2 or len([k for k in keys if k not in ALONE]) < 2:
        return NOTHING_TO_SHARE
    config, plan = ctx.config, getattr(ctx.dataset, "plan", None)
    # From a dataset the work is reading its frames: a few do not pay for starting workers.
    if plan is not None and not use_pool(len(plan.grid) + len(plan.repeated), jobs):
        return NOTHING_TO_SHARE
    # A dataset's rigs replay it: only their alarms are the config's.
    roles = [] if plan is not None else [(role, config.plugins[role].type)
                                         for role in ("stage", "strobe", "camera")]
    roles += [("alarm", a.type) for a in config.alarms]
    for role, kind in roles:
        # Rigs of types that hold no device (their registration says so) may be built twice.
        registration = ctx.registry.get(role, kind)
        if registration is None or not registration.process_safe:
            return (f"the rig's {role} ({kind}) may hold a device, which two processes cannot "
                    "share")
    return ""


def _open_worker(config: Config, quick: bool, dataset) -> None:
    registry = build_registry(make_plugin_manager())
    _worker["ctx"] = EvalContext(config, registry, quick=quick, dataset=dataset)


def _ready() -> None:
    """Nothing: submitted once per worker so that all start (and import) at once."""


def _run(key: str, calibration, unreadable: dict[str, list[str]] | None):
    """One section in this worker, with the parent's calibration and, for a dataset, the
    frames noted unreadable so far; returns the section, its seconds and the frames it noted."""
    ctx: EvalContext = _worker["ctx"]
    ctx._calibration = calibration
    if ctx.dataset is not None:
        ctx.dataset.unreadable = {step: list(v) for step, v in (unreadable or {}).items()}
    t0 = time.perf_counter()
    section = run_section(key, ctx)
    seconds = time.perf_counter() - t0
    # Rendered here, in parallel, rather than one after another when the report is written.
    section.plots = {name: png(fig) for name, fig in section.plots.items()}
    noted = {}
    if ctx.dataset is not None:
        before = unreadable or {}
        noted = {step: v[len(before.get(step, [])):] for step, v in ctx.dataset.unreadable.items()}
    return section, seconds, noted


def run_sections(ctx: EvalContext, keys: list[str], jobs: int, done: Done) -> list[Section]:
    """The sections ``keys`` (in that order) with ``jobs`` workers; ``done`` hears of each as
    it ends. The caller has checked :func:`why_serial`."""
    out: dict[str, Section] = {}
    shared = [k for k in keys if k not in ALONE]
    dataset = ctx.dataset
    with process_pool(jobs, _open_worker, (ctx.config, ctx.quick, dataset)) as pool:
        for _ in range(jobs):
            pool.submit(_ready)  # the workers start while the calibration below is made
        calibration = ctx.calibration()
        # A copy: the work is pickled when a worker takes it, by when this one has grown.
        unreadable = ({step: list(v) for step, v in dataset.unreadable.items()}
                      if dataset is not None else None)
        order = sorted(shared, key=lambda k: -COST_S.get(k, 10.0))
        futures = {pool.submit(_run, k, calibration, unreadable): k for k in order}
        pending = set(futures)
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for future in sorted(finished, key=lambda f: order.index(futures[f])):
                try:
                    section, seconds, noted = future.result()
                except BrokenProcessPool:
                    lost = [k for k in order if k not in out]
                    raise WorkerCrashed("a worker process died; sections not measured: "
                                        + ", ".join(lost)) from None
                for step, messages in noted.items():
                    dataset.unreadable.setdefault(step, []).extend(messages)
                out[futures[future]] = section
                done(section, seconds)
                ctx.progress("sections", len(out), len(keys))
    for key in keys:
        if key in ALONE:
            t0 = time.perf_counter()
            out[key] = run_section(key, ctx)
            done(out[key], time.perf_counter() - t0)
    return [out[k] for k in keys]

