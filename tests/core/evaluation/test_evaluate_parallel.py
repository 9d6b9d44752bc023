"""`dropwatch evaluate --jobs`: sections measured on worker processes give the figures the serial
run gives, in the report's order; a rig with devices stays serial; a dead worker is one line."""

from __future__ import annotations

import json
import math
import os
from types import SimpleNamespace

import pytest

from dropwatch.api import Registration, Settings, hookimpl
from dropwatch.evaluation import parallel_sections as eval_parallel
from dropwatch.evaluation.sections import run_section
from dropwatch.plugin_host import build_registry, make_plugin_manager

from cli_helpers import run

# Cheap sections once the session's calibration is made; timing is one that stays in-process.
KEYS = ["calibration", "resolution", "velocity", "models", "timing"]
EXIT_RUNTIME, EXIT_INPUT = 1, 2


def same(a, b, path="") -> list[str]:
    """Where two figure trees differ beyond floating-point noise."""
    if isinstance(a, dict) and isinstance(b, dict):
        if set(a) != set(b):
            return [f"{path}: keys {sorted(set(a) ^ set(b))}"]
        return [d for k in a for d in same(a[k], b[k], f"{path}/{k}")]
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        if len(a) != len(b):
            return [f"{path}: length {len(a)} != {len(b)}"]
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in same(x, y, f"{path}[{i}]")]
    if isinstance(a, float) and isinstance(b, float):
        ok = (math.isnan(a) and math.isnan(b)) or math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12)
        return [] if ok else [f"{path}: {a} != {b}"]
    return [] if a == b else [f"{path}: {a!r} != {b!r}"]


def figures(section) -> dict:
    return json.loads(json.dumps(section.figures, default=float))


def test_sections_on_two_workers_give_the_serial_figures(ctx):
    serial = [run_section(k, ctx) for k in KEYS]
    ended = []
    pooled = eval_parallel.run_sections(ctx, KEYS, 2, lambda s, seconds: ended.append(s.key))
    assert [s.key for s in pooled] == KEYS and sorted(ended) == sorted(KEYS)
    assert ended[-1] == "timing"  # alone, after the workers
    for a, b in zip(serial, pooled):
        if a.key == "timing":
            continue  # wall-clock figures
        assert same(figures(a), figures(b)) == [], a.key
        assert [t.rows for t in a.tables] == [t.rows for t in b.tables], a.key
        assert a.notes == b.notes and list(a.plots) == list(b.plots)
        # Rendered in the worker (bytes), so it really ran there.
        assert all(p[:8] == b"\x89PNG\r\n\x1a\n" for p in b.plots.values())


def _config(stage="sim", alarms=("log",)):
    plugins = {r: SimpleNamespace(type=stage if r == "stage" else "sim")
               for r in ("stage", "strobe", "camera")}
    return SimpleNamespace(plugins=plugins, alarms=[SimpleNamespace(type=a) for a in alarms])


def test_a_rig_with_devices_runs_one_section_at_a_time(sim_registry):
    def why(config, jobs=2, keys=KEYS):
        ctx = SimpleNamespace(config=config, dataset=None, registry=sim_registry)
        return eval_parallel.why_serial(ctx, jobs, keys)

    assert why(_config()) == ""
    assert "stage (velmex)" in why(_config(stage="velmex"))
    assert "alarm (modbus_server)" in why(_config(alarms=("log", "modbus_server")))
    assert why(_config(), jobs=1) == eval_parallel.NOTHING_TO_SHARE
    assert why(_config(), keys=["timing", "resolution"]) == eval_parallel.NOTHING_TO_SHARE


def test_whether_a_type_may_run_in_workers_is_its_registration_s_word():
    # A third party's simulated stage says it holds no device: its rigs may run in workers; the
    # same type without the word is taken to hold one.
    def registry_with(process_safe):
        class ThirdParty:
            @hookimpl
            def dropwatch_stages(self):
                yield Registration("bench_stage", object, Settings, "a simulated stage",
                                   process_safe=process_safe)

        return build_registry(make_plugin_manager([ThirdParty()]))

    for safe, expected in ((True, ""), (False, "the rig's stage (bench_stage) may hold a device")):
        ctx = SimpleNamespace(config=_config(stage="bench_stage"), dataset=None,
                              registry=registry_with(safe))
        assert eval_parallel.why_serial(ctx, 2, KEYS).startswith(expected)


def crash_in_resolution(key, calibration, unreadable):
    """The worker's section runner, killing its process on one section (imported by name in the
    worker)."""
    if key == "resolution":
        os._exit(3)
    return eval_parallel._run(key, calibration, unreadable)  # in the worker: the module's own


def test_a_dead_worker_is_one_line_naming_the_sections(capsys, tmp_path, monkeypatch):
    monkeypatch.setattr(eval_parallel, "_run", crash_in_resolution)
    code, _, err = run(capsys, "evaluate", "--quick", "--out", tmp_path / "r", "--sections",
                       "calibration,resolution", "--jobs", 2)
    assert code == EXIT_RUNTIME
    lines = [line for line in err.strip().splitlines() if line.startswith("dropwatch:")]
    assert lines == [lines[-1]] and "a worker process died; sections not measured: " in lines[0]
    assert "resolution" in lines[0] and not (tmp_path / "r" / "report.json").exists()


@pytest.mark.parametrize("jobs", ["0", "many"])
def test_bad_jobs_is_one_line_exit_2(capsys, tmp_path, jobs):
    code, _, err = run(capsys, "evaluate", "--quick", "--out", tmp_path, "--jobs", jobs)
    assert code == EXIT_INPUT and err.count("\n") == 1
    assert err.startswith(f"dropwatch: error: --jobs: {jobs!r} is invalid: must be a whole number")
