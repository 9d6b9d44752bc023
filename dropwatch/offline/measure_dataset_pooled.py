"""``measure`` and ``detect`` over worker processes: the dataset's rows in chunks, each worker
with its own replay rig, opened once; the rows come back in manifest order, exactly as the
in-process pass (:func:`.offline.measure_rows`, :func:`.offline.detect_rows`) gives them.
"""

from __future__ import annotations

import dataclasses
import logging
from typing import Callable, Iterator

from dropwatch.config import Config, PluginChoice
from dropwatch.geometry.calibration import Calibration
from dropwatch.offline import measure_dataset
from dropwatch.offline.worker_pool import in_order, process_pool
from dropwatch.plugin_host import build_registry, make_plugin_manager
from dropwatch.storage.datasets import Dataset

log = logging.getLogger(__name__)

CHUNK_ROWS = 32  # rows per task: ~0.5 s of work, so the pool's overhead per task is small
# A pool takes ~1 s to start (every worker imports the plugins); below this many chunks per
# worker the rows are done in this process.
MIN_CHUNKS_PER_JOB = 2

_worker: dict = {}  # one worker process's rig and what it measures with, set by _open_worker


def use_pool(n_rows: int, jobs: int) -> bool:
    return jobs > 1 and n_rows >= MIN_CHUNKS_PER_JOB * jobs * CHUNK_ROWS


def _open_worker(config: Config, dataset: Dataset, detector: PluginChoice,
                 cal: Calibration | None) -> None:
    registry = build_registry(make_plugin_manager())
    rig = measure_dataset.open_replay_rig(dataset, config, registry, detector)
    _worker.update(rig=rig, registry=registry, dataset=dataset, cal=cal,
                   pair=cal.pair() if cal is not None else None,
                   timeout_s=config.core.monitor.grab_timeout_s)


def _chunk(start: int, stop: int, one_row: Callable) -> tuple[list[list[dict]], Exception | None]:
    """``one_row(row)`` for rows ``start:stop``: a list of output rows per manifest row, and
    the exception that stopped the chunk (None: it ran to the end). The rows done before an
    exception are returned, as the in-process pass would have written them."""
    w = _worker
    rows = w["dataset"].rows[start:stop]
    rig = w["rig"]
    previous, rig.camera = rig.camera, measure_dataset.replay_camera(rig, w["dataset"],
                                                                     w["registry"], rows)
    previous.close()
    out: list[list[dict]] = []
    try:
        for row in rows:
            out.append(one_row(row))
    except Exception as exc:
        return out, exc
    return out, None


def _measure_chunk(start: int, stop: int):
    w = _worker
    return _chunk(start, stop, lambda row: [measure_dataset.measure_row(w["rig"], row, w["cal"],
                                                                w["pair"], w["timeout_s"])])


def _detect_chunk(start: int, stop: int):
    return _chunk(start, stop, lambda row: measure_dataset.detect_row(_worker["rig"], row,
                                                              _worker["timeout_s"]))


# Looked up when the work is submitted, so a test can put a crashing chunk function here.
CHUNK_FUNCTIONS = {"measured": _measure_chunk, "detected": _detect_chunk}


def pooled_rows(verb: str, dataset: Dataset, config: Config, detector: PluginChoice,
                cal: Calibration | None, jobs: int,
                progress: measure_dataset.Progress | None = None) -> Iterator[dict[str, str]]:
    """The output rows of every manifest row, in manifest order, from ``jobs`` workers;
    ``verb`` (``measured`` or ``detected``) picks the work. A worker that dies raises
    :class:`.parallel.WorkerCrashed` naming the manifest lines not done."""
    rows = dataset.rows
    spans = [(a, min(a + CHUNK_ROWS, len(rows))) for a in range(0, len(rows), CHUNK_ROWS)]

    def lost(i: int) -> str:
        first, last = rows[spans[i][0]], rows[-1]
        return (f"the rows on manifest lines {first.line}–{last.line} ({len(rows) - spans[i][0]} "
                f"rows, from {first.image}) were not {verb}")

    fn = CHUNK_FUNCTIONS[verb]
    log.info("%d rows in %d chunks on %d worker processes", len(rows), len(spans), jobs)
    # No alarms on the workers' rigs: measure and detect raise no events, and an alarm that
    # holds a port (a Modbus server, a serial line) cannot be opened by three processes.
    quiet = dataclasses.replace(config, alarms=())
    with process_pool(jobs, _open_worker, (quiet, dataset, detector, cal)) as pool:
        futures = [pool.submit(fn, a, b) for a, b in spans]
        done = 0
        for outs, error in in_order(futures, lost):
            for out in outs:
                yield from out
                done += 1
                if progress:
                    progress(done, len(rows))
            if error is not None:
                raise error


def measure_rows(rig, dataset: Dataset, cal: Calibration, config: Config,
                 detector: PluginChoice, jobs: int,
                 progress: measure_dataset.Progress | None = None) -> Iterator[dict[str, str]]:
    """:func:`.offline.measure_rows` on ``rig``, or on ``jobs`` workers' own rigs (of
    ``config`` with ``detector``) when the dataset is big enough to pay for them."""
    timeout_s = config.core.monitor.grab_timeout_s
    if not use_pool(len(dataset.rows), jobs):
        return measure_dataset.measure_rows(rig, dataset, cal, timeout_s, progress)
    return pooled_rows("measured", dataset, config, detector, cal, jobs, progress)


def detect_rows(rig, dataset: Dataset, config: Config, detector: PluginChoice, jobs: int,
                progress: measure_dataset.Progress | None = None) -> Iterator[dict[str, str]]:
    """:func:`.offline.detect_rows`, on ``jobs`` workers as :func:`measure_rows`."""
    timeout_s = config.core.monitor.grab_timeout_s
    if not use_pool(len(dataset.rows), jobs):
        return measure_dataset.detect_rows(rig, dataset, timeout_s, progress)
    return pooled_rows("detected", dataset, config, detector, None, jobs, progress)
