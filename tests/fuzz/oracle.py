"""Run one fuzz case of a dropwatch command and judge it.

The oracle (issue 15): exit 0 with honest output (no ``ok`` droplet without a finite position,
every number finite, no traceback logged), or exit 2 with exactly one line on stderr starting
``dropwatch: error:``. Anything else, a traceback escaping ``main``, another exit status, or a
case still running after :data:`CASE_TIMEOUT_S`, is a failure. Failures are collected, not
raised at the first, so one run reports every distinct one, grouped by its cause. A case that
raises the process's peak memory by over :data:`MAX_GROWTH_MB` fails too (the peak is a
high-water mark: the first such case is caught, a later smaller one may not be).
"""

from __future__ import annotations

import contextlib
import csv
import difflib
import functools
import io
import logging
import math
import re
import resource
import signal
import sqlite3
import subprocess
import sys
import time
import traceback
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path

import mutate
import yaml

from dropwatch.cli.main import main

CASE_TIMEOUT_S = 20.0
MAX_GROWTH_MB = 256  # a case that raises the process's peak memory by more has a failure
NON_FINITE = re.compile(r"(?<![\w.])[-+]?(nan|inf|infinity)(?![\w])", re.IGNORECASE)


class CaseTimeout(BaseException):
    """Raised in the case's thread when it outlives its bound (not an Exception: dropwatch's
    own handlers must not swallow it)."""


@dataclass
class Outcome:
    code: int | None  # None: no exit (a traceback escaped, or the case hung)
    out: str
    err: str
    seconds: float
    crash: str = ""  # the escaped exception, formatted
    where: str = ""  # innermost dropwatch frame of the escaped exception
    growth_mb: float = 0.0  # how far the case raised the process's peak resident memory


def _innermost_dropwatch_frame(tb) -> str:
    frames = [f for f in traceback.extract_tb(tb) if "dropwatch" in f.filename
              or "/plugins/" in f.filename]
    if not frames:
        return ""
    f = frames[-1]
    return f"{'/'.join(Path(f.filename).parts[-2:])}:{f.name}"


def run_in_process(argv: list[str], timeout_s: float = CASE_TIMEOUT_S) -> Outcome:
    """``dropwatch ARGV`` through ``main`` with its stdout, stderr and log lines captured."""
    out, err = io.StringIO(), io.StringIO()
    handler = logging.StreamHandler(err)
    handler.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))
    root = logging.getLogger()
    level = root.level
    root.addHandler(handler)
    root.setLevel(logging.WARNING)

    def expire(*_):
        raise CaseTimeout()

    previous = signal.signal(signal.SIGALRM, expire)
    # pytest-timeout may have its own alarm set: it is put back, less this case's time, after
    outer_s, _ = signal.setitimer(signal.ITIMER_REAL, timeout_s)
    start = time.monotonic()
    peak_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    code, crash, where = None, "", ""
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = main([str(a) for a in argv])
    except CaseTimeout:
        crash = f"hang: still running after {timeout_s:g} s"
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    except BaseException as exc:  # what a real process would print as a traceback, exit 1
        crash = "".join(traceback.format_exception(exc))
        where = _innermost_dropwatch_frame(exc.__traceback__)
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
        if outer_s:
            signal.setitimer(signal.ITIMER_REAL, max(outer_s - (time.monotonic() - start), 1e-3))
        root.removeHandler(handler)
        root.setLevel(level)
    growth_mb = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - peak_kb) / 1024
    return Outcome(code, out.getvalue(), err.getvalue(), time.monotonic() - start, crash, where,
                   growth_mb)


def run_subprocess(argv: list[str], cwd: Path, timeout_s: float = CASE_TIMEOUT_S) -> Outcome:
    start = time.monotonic()
    try:
        proc = subprocess.run([sys.executable, "-m", "dropwatch", *map(str, argv)], cwd=cwd,
                              capture_output=True, text=True, timeout=timeout_s)
    except subprocess.TimeoutExpired as exc:
        return Outcome(None, str(exc.stdout or ""), str(exc.stderr or ""),
                       time.monotonic() - start, f"hang: still running after {timeout_s:g} s")
    crash = proc.stderr if "Traceback (most recent call last)" in proc.stderr else ""
    frames = re.findall(r'File "([^"]*(?:dropwatch|plugins)[^"]*)", line \d+, in (\S+)', crash)
    where = f"{'/'.join(Path(frames[-1][0]).parts[-2:])}:{frames[-1][1]}" if frames else ""
    return Outcome(proc.returncode, proc.stdout, proc.stderr, time.monotonic() - start, crash,
                   where)


# --- honest output --------------------------------------------------------------------------


def _non_finite_cells(rows: list[dict[str, str]], what: str) -> list[str]:
    for i, row in enumerate(rows):
        for key, cell in row.items():
            try:
                value = float(cell)
            except (TypeError, ValueError):
                continue
            if not math.isfinite(value):
                return [f"{what} row {i} {key} = {cell}"]
    return []


def csv_problems(path: Path, position: tuple[str, ...],
                 max_error_um: float | None = None) -> list[str]:
    """An ``ok`` row without finite ``position`` columns, or any non-finite number; with
    ``max_error_um``, an ``ok`` row farther than that from the stage position (the dataset is
    the simulated rig's own, so only a wrong calibration puts it there)."""
    if not path.is_file():
        return [f"exit 0 but no {path.name} written"]
    with open(path, newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    for i, row in enumerate(rows):
        if row.get("status") == "ok":
            try:
                if all(math.isfinite(float(row[c])) for c in position):
                    continue
            except (KeyError, TypeError, ValueError):
                pass
            return [f"status ok without a finite {'/'.join(position)} (row {i}: "
                    f"{ {c: row.get(c) for c in position} })"]
    if max_error_um is not None:
        for i, row in enumerate(rows):
            error = row.get("error_um")  # empty: no stage position at the frame's delay
            if row.get("status") == "ok" and error and not float(error) <= max_error_um:
                return [f"status ok {error} µm from the stage position (row {i}; the rig's "
                        f"own calibration gives under 1 µm)"]
    return _non_finite_cells(rows, path.name)


def record_problems(path: Path) -> list[str]:
    """An ``ok`` droplet of the record without a finite position, or a non-finite number."""
    if not path.is_file():
        return ["exit 0 but no record written"]
    db = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    try:
        bad = db.execute("SELECT cycle, frame_index, x_um, y_um, z_um FROM droplets WHERE "
                         "status = 'ok'").fetchall()
        for row in bad:
            if not all(isinstance(v, float) and math.isfinite(v) for v in row[2:]):
                return [f"droplet ok without a finite position (cycle {row[0]}, frame "
                        f"{row[1]}: {row[2:]})"]
        for table in ("droplets", "cycles"):
            for row in db.execute(f"SELECT * FROM {table}"):
                if any(isinstance(v, float) and not math.isfinite(v) for v in row):
                    return [f"a non-finite number in the record's {table}: {row}"]
    finally:
        db.close()
    return []


# --- judging and reporting -------------------------------------------------------------------


def _normal(line: str) -> str:
    """A message with its variable parts (numbers, paths, quoted values) blanked, to group."""
    line = re.sub(r"(?<![\w.])/[^\s:]+", "<path>", line)
    line = re.sub(r"'[^']*'|\"[^\"]*\"", "<q>", line)
    line = re.sub(r"\d+(\.\d+)?(e[-+]?\d+)?", "#", line)
    return line[:110]


def judge(outcome: Outcome, honest) -> tuple[str, str] | None:
    """None if the case passes; else (signature to group by, what it printed)."""
    if outcome.crash.startswith("hang"):
        return "hang", outcome.crash
    if outcome.growth_mb > MAX_GROWTH_MB:
        return (f"peak memory raised by over {MAX_GROWTH_MB} MB",
                f"{outcome.growth_mb:.0f} MB more; exit {outcome.code}: "
                f"{outcome.err.strip()[-200:]}")
    if outcome.crash:
        last = outcome.crash.strip().splitlines()[-1]
        return (f"traceback {last.split(':')[0]} in {outcome.where or '?'}",
                last[:300])
    err_lines = [line for line in outcome.err.splitlines() if line.strip()]
    if outcome.code == 2:
        if len(err_lines) == 1 and err_lines[0].startswith("dropwatch: error: "):
            return None
        first = next((x for x in err_lines if "Error" in x or "error" in x), err_lines[0]
                     if err_lines else "(nothing)")
        return (f"exit 2 with {len(err_lines)} stderr lines: {_normal(first)}",
                " | ".join(err_lines[-4:])[:300])
    if outcome.code != 0:
        said = ([x for x in err_lines if x.startswith("dropwatch: ")]
                or [x for x in err_lines if "error" in x.lower()] or err_lines[-1:] or [""])
        return f"exit {outcome.code}: {_normal(said[0])}", said[0][:300]
    if "Traceback (most recent call last)" in outcome.err:
        last = [x for x in err_lines if not x.startswith(" ")][-1]
        return f"exit 0 with a traceback logged: {_normal(last)}", last[:300]
    printed = NON_FINITE.search(outcome.out + "\n" + outcome.err)
    if printed:
        text = outcome.out + "\n" + outcome.err
        around = text[max(printed.start() - 80, 0):printed.end() + 40].replace("\n", " | ")
        return "exit 0 printing a non-finite number", around
    problems = honest()
    if problems:
        return f"exit 0 but {_normal(problems[0])}", problems[0][:300]
    return None


@functools.cache
def _baselines(original: bytes) -> list[list[str]]:
    """The original's lines, and the lines the dumper writes for its tree."""
    bases = [original.decode("utf-8", "replace").splitlines()]
    try:
        bases.append(mutate.dump(mutate._parsed(original.decode("utf-8"))).splitlines())
    except (yaml.YAMLError, UnicodeDecodeError):  # a CSV that is no YAML mapping, say
        pass
    return bases


def excerpt(original: bytes, mutated: bytes) -> str:
    """The first changed lines of the input, to show beside a failure: against the original
    text, or against it as the YAML dumper writes it (a tree mutation is dumped so)."""
    new = mutated.decode("utf-8", "replace").splitlines()
    diffs = [[line for line in difflib.unified_diff(base, new, lineterm="", n=0)
              if line.startswith("+") and not line.startswith("+++")]
             for base in _baselines(original)]
    added = min(diffs, key=len)
    text = " | ".join(added[:3]) if added else repr(mutated[:80])
    return text[:200]


@dataclass
class Failures:
    """Every failing case of one fuzz test, grouped by signature."""

    what: str
    cases: int = 0
    seconds: float = 0.0
    groups: OrderedDict = field(default_factory=OrderedDict)

    slowest: tuple[float, str] = (0.0, "")

    def check(self, case: str, argv: list[str], outcome: Outcome, honest, shown: str) -> None:
        self.cases += 1
        self.seconds += outcome.seconds
        self.slowest = max(self.slowest, (outcome.seconds, f"{argv[0]} {case}"))
        failure = judge(outcome, honest)
        if failure is None:
            return
        signature, printed = failure
        entries = self.groups.setdefault(signature, [])
        entries.append((f"{argv[0]} {case}", shown, printed))

    def report(self) -> str:
        lines = [f"{self.what}: {sum(len(v) for v in self.groups.values())} of {self.cases} "
                 f"cases failed, {len(self.groups)} distinct failures ({self.seconds:.1f} s "
                 f"in dropwatch; slowest {self.slowest[0]:.1f} s: {self.slowest[1][:80]}):"]
        for n, (signature, entries) in enumerate(self.groups.items(), 1):
            case, shown, printed = entries[0]
            commands = sorted({e[0].split()[0] for e in entries})
            lines += [f"{n}. {signature}  [{len(entries)} case(s): {', '.join(commands)}]",
                      f"   e.g. {case}", f"   input: {shown}", f"   printed: {printed}"]
        return "\n".join(lines)

    def assert_none(self) -> None:
        assert not self.groups, self.report()
