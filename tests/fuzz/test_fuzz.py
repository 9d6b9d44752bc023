"""The fuzz test of issue 15: configs, calibration files, dataset manifests and dataset.yaml,
and frames, mutated at random (hypothesis, derandomized: the same cases every run), each fed to
the real command in process with a tiny workload.

Each case must exit 0 with honest output or exit 2 with one ``dropwatch: error:`` line
(:mod:`oracle`); a test collects every failing case and fails once, listing each distinct
failure with an example case, an excerpt of its input and what dropwatch printed. The whole
module runs in well under a minute on two cores (measured: see the report of issue 15).
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import yaml
from hypothesis import HealthCheck, Phase, example, given, settings
from hypothesis import strategies as st

from mutate import BOMB, csv_mutation, frame_mutation, png_bomb, yaml_mutation
from oracle import Failures, csv_problems, excerpt, record_problems, run_in_process, \
    run_subprocess

MAX_ERROR_UM = 5.0  # the simulated rig's own calibration measures its frames within 1 µm
RUN_FOCUS = ("monitor", "strobe", "camera", "stage", "alarms", "scene", "rig", "process")
CAL_FOCUS = ("P", "Q", "lens", "view_sigma_px", "model", "delay_us", "mirror_plane",
             "residuals", "rig", "dropwatch_calibration")


def fuzz(examples: int):
    """Hypothesis settings of a fuzz test: fixed cases (the explicit ones, then ``examples``
    drawn, times ``$DROPWATCH_FUZZ_SCALE`` for a deeper search by hand), no shrinking (every
    failure is kept and reported, not minimised), no example database, no deadline per
    case."""
    scale = int(os.environ.get("DROPWATCH_FUZZ_SCALE") or 1)
    return settings(max_examples=examples * scale, derandomize=True, database=None, deadline=None,
                    phases=[Phase.explicit, Phase.generate],
                    suppress_health_check=list(HealthCheck))


class Cases:
    """A fresh working folder per case (relative outputs of a mutated config land there)."""

    def __init__(self, root: Path) -> None:
        self.root, self.n = root, 0

    def next(self) -> Path:
        self.n += 1
        folder = self.root / f"case{self.n:03d}"
        folder.mkdir()
        os.chdir(folder)
        return folder

    def judge(self, failures: Failures, what: str, argv: list, folder: Path, shown: str,
              max_error_um: float | None = None) -> None:
        """Run this case's ``argv`` in process and judge it (:func:`honest_for` ``folder``)."""
        failures.check(f"case{self.n:03d}: {what}", argv, run_in_process(argv),
                       honest_for(argv, folder, max_error_um), shown)


def run_argv(config, calibration, folder: Path) -> list:
    return ["run", config, "--cycles", "2", "--calibration", calibration, "--record",
            folder / "run.sqlite"]


def measure_argv(dataset, calibration, folder: Path) -> list:
    return ["measure", "--dataset", dataset, "--calibration", calibration, "--out",
            folder / "m.csv", "--jobs", "1"]


def detect_argv(dataset, folder: Path) -> list:
    return ["detect", "--dataset", dataset, "--out", folder / "d.csv", "--jobs", "1"]


def honest_for(argv: list, folder: Path, max_error_um: float | None = None):
    """What exit 0 must have written; ``max_error_um``: how far from the stage an ``ok``
    position may be (for an intact dataset measured with a calibration that loaded)."""
    command = argv[0]
    if command == "run":
        return lambda: record_problems(folder / "run.sqlite")
    if command == "measure":
        return lambda: csv_problems(folder / "m.csv", ("x_um", "y_um", "z_um"), max_error_um)
    return lambda: csv_problems(folder / "d.csv", ("u_px", "v_px"))


def test_mutated_configs(seeds, tmp_path):
    failures, cases = Failures("configs (run --cycles 2)"), Cases(tmp_path)
    original = seeds.config_text.encode()

    @fuzz(48)
    @given(yaml_mutation(seeds.config_text, focus=RUN_FOCUS))
    def case(mutation):
        raw, what = mutation
        folder = cases.next()
        config = folder / "rig.yaml"
        config.write_bytes(raw)
        argv = run_argv(config, seeds.calibration, folder)
        cases.judge(failures, what, argv, folder, excerpt(original, raw))

    case()
    failures.assert_none()


def test_mutated_calibrations(seeds, tmp_path):
    failures, cases = Failures("calibrations (measure / run --cycles 2)"), Cases(tmp_path)
    original = seeds.calibration.read_bytes()

    @fuzz(24)
    @given(yaml_mutation(original.decode(), focus=CAL_FOCUS), st.integers(0, 3))
    def case(mutation, runner):
        with_run = runner == 0  # a quarter of the cases run the rig, the others measure
        raw, what = mutation
        folder = cases.next()
        calibration = folder / "cal.yaml"
        calibration.write_bytes(raw)
        argv = (run_argv(seeds.config, calibration, folder) if with_run
                else measure_argv(seeds.dataset, calibration, folder))
        cases.judge(failures, what, argv, folder, excerpt(original, raw), MAX_ERROR_UM)

    case()
    failures.assert_none()


def test_mutated_dataset_manifests_and_specs(seeds, tmp_path):
    failures, cases = Failures("manifest.csv and dataset.yaml (detect / measure)"), Cases(
        tmp_path)
    manifest = (seeds.dataset / "manifest.csv").read_text(encoding="utf-8")
    spec = (seeds.dataset / "dataset.yaml").read_text(encoding="utf-8")

    @fuzz(24)
    @given(st.one_of(csv_mutation(manifest).map(lambda m: ("manifest.csv", *m)),
                     yaml_mutation(spec).map(lambda m: ("dataset.yaml", *m))), st.booleans())
    def case(mutation, with_measure):
        name, raw, what = mutation
        folder = cases.next()
        dataset = seeds.dataset_copy(folder / "ds")
        original = (dataset / name).read_bytes()
        (dataset / name).write_bytes(raw)
        argv = (measure_argv(dataset, seeds.calibration, folder) if with_measure
                else detect_argv(dataset, folder))
        cases.judge(failures, f"{name}: {what}", argv, folder, excerpt(original, raw))

    case()
    failures.assert_none()


def test_corrupt_frames(seeds, tmp_path):
    failures, cases = Failures("frames (detect / measure)"), Cases(tmp_path)
    png = (seeds.dataset / "00000-monitor.png").read_bytes()

    @fuzz(12)
    @given(frame_mutation(png), st.booleans())
    @example(("bomb", None, BOMB), False)  # the cases, whatever is drawn
    @example(("directory", None, "a directory in place of the frame"), True)
    def case(mutation, with_measure):
        op, raw, what = mutation
        raw = png_bomb() if op == "bomb" else raw
        folder = cases.next()
        dataset = seeds.dataset_copy(folder / "ds")
        frame = dataset / "00000-monitor.png"
        frame.unlink()
        if op == "directory":
            frame.mkdir()
        elif op == "symlink_loop":
            frame.symlink_to(frame.name)
        elif raw is not None:
            frame.write_bytes(raw)
        argv = (measure_argv(dataset, seeds.calibration, folder) if with_measure
                else detect_argv(dataset, folder))
        cases.judge(failures, what, argv, folder, what)

    case()
    failures.assert_none()


def subprocess_case(name: str, seeds, folder: Path) -> tuple[list, str]:
    """(argv, what was mutated) of one case run as a real process."""
    folder.mkdir()
    if name == "config_nan_bound":
        old, new = "box_um: {x: [-150, 150]", "box_um: {x: [.nan, 150]"
        assert old in seeds.config_text
        config = folder / "rig.yaml"
        config.write_text(seeds.config_text.replace(old, new), encoding="utf-8")
        return run_argv(config, seeds.calibration, folder), new
    if name == "calibration_nan_in_P":
        data = yaml.safe_load(seeds.calibration.read_text(encoding="utf-8"))
        data["P"][0][0] = float("nan")
        calibration = folder / "cal.yaml"
        calibration.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
        return measure_argv(seeds.dataset, calibration, folder), "P[0][0] = .nan"
    dataset = seeds.dataset_copy(folder / "ds")
    frame = dataset / "00000-monitor.png"
    frame.write_bytes(frame.read_bytes()[:5000])
    return detect_argv(dataset, folder), "00000-monitor.png cut at 5000 bytes"


def test_a_few_cases_as_real_processes(seeds, tmp_path):
    # The in-process runs stand for real ones: these check that a process is judged alike
    # (a traceback there is exit 1). Run side by side: a process takes seconds to start.
    failures = Failures("real processes")
    names = ["config_nan_bound", "calibration_nan_in_P", "frame_truncated"]
    cases = {name: subprocess_case(name, seeds, tmp_path / name) for name in names}
    with ThreadPoolExecutor(len(cases)) as pool:
        outcomes = dict(zip(cases, pool.map(
            lambda name: run_subprocess(cases[name][0], tmp_path / name, timeout_s=60), cases)))
    for name, (argv, shown) in cases.items():
        failures.check(name, argv, outcomes[name],
                       honest_for(argv, tmp_path / name, MAX_ERROR_UM), shown)
    failures.assert_none()
