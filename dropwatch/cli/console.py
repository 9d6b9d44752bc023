"""What a person watching sees: a live status line, progress bars and the end-of-run summary."""

from __future__ import annotations

import contextlib
import time

import numpy as np
from rich.console import Console
from rich.live import Live
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from dropwatch.monitor.loop_head_watch import status_word
from dropwatch.monitor.run_stats import RunStats
from dropwatch.types import CycleRecord, DropletStatus

NON_TTY_PERIOD_S = 2.0  # without a terminal, a status line every so often instead of a live one


def status_text(stats: RunStats) -> str:
    """One line: counts, the last droplet's position (on a head: how many nozzles are watched
    and which are not jetting) and velocity (a head's: its nozzles' mean), landing, alarms."""
    last = stats.last
    pos = vel = "-"
    where = "pos"
    if last is not None and last.nozzles:
        where, pos = "head", status_word(list(stats.latest.values()))
    elif last is not None:
        first = last.droplets[0]
        if first.status is DropletStatus.OK:
            pos = f"({first.x_um:+.1f}, {first.y_um:+.1f}, {first.z_um:+.1f}) µm"
    if last is not None:
        if last.velocity is not None:
            v = last.velocity
            vel = f"({v.vx_m_s:+.3f}, {v.vy_m_s:+.3f}, {v.vz_m_s:+.3f}) m/s"
    vol = f"  vol {stats.volume_pl:.1f} pL" if stats.volume_pl == stats.volume_pl else ""
    alarms = ", ".join(f"{k} {n}" for k, n in sorted(stats.events.items())) or "none"
    lands = ""
    p = last.process if last is not None else None
    if p is not None and p.landed:
        lands = f"  lands ({p.landing_x_um:+.1f}, {p.landing_y_um:+.1f}) µm"
        if p.error_x_um == p.error_x_um:
            lands += f" off by {np.hypot(p.error_x_um, p.error_y_um):.1f} µm"
    return (f"cycle {stats.cycles}  {stats.droplets_per_s:.0f} drops/s  located "
            f"{stats.located}/{stats.droplets}  {where} {pos}  vel {vel}{vol}{lands}  alarms: "
            f"{alarms}")


class StatusLine:
    def __init__(self, console: Console) -> None:
        self.console = console
        self._live = Live(console=console, refresh_per_second=8, transient=False) \
            if console.is_terminal else None
        self._last_print = 0.0

    def __enter__(self):
        if self._live:
            self._live.__enter__()
        return self

    def __exit__(self, *exc):
        if self._live:
            self._live.__exit__(*exc)

    def update(self, record: CycleRecord, stats: RunStats) -> None:
        now = time.monotonic()
        if self._live:
            self._live.update(status_text(stats))
        elif now - self._last_print >= NON_TTY_PERIOD_S:
            self._last_print = now
            self.console.print(status_text(stats), highlight=False, soft_wrap=True)


def print_summary(console: Console, stats: RunStats, record_path, dispatcher=None,
                  process=None, record_note: str = "", interrupted: str = "") -> None:
    """The end-of-run table; ``record_note``: what the record lacks, if anything;
    ``interrupted``: how a signal stopped the run ("" if none did)."""
    title = "dropwatch run summary" + (" (interrupted)" if interrupted else "")
    table = Table(title=title, show_header=False)
    if interrupted:
        table.add_row("ended", interrupted)
    table.add_row("cycles", str(stats.cycles))
    table.add_row("droplets located", f"{stats.located} of {stats.droplets}")
    table.add_row("elapsed", f"{stats.elapsed_s:.2f} s ({stats.droplets_per_s:.0f} drops/s)")
    if stats.total_s:
        t = np.asarray(stats.total_s) * 1e3
        table.add_row("cycle time", f"median {np.median(t):.2f} ms, p99 "
                                    f"{np.percentile(t, 99):.2f} ms")
    if stats.volume_pl == stats.volume_pl:
        table.add_row("droplet volume", f"{stats.volume_pl:.2f} pL (the last sized cycle's)")
    if stats.landed:
        rms = np.sqrt(stats.landing_error_sq_um2 / stats.landed)
        table.add_row("landing error", f"RMS {rms:.2f} µm, max {stats.landing_error_max_um:.2f} "
                                       f"µm over {stats.landed} droplets")
    if process is not None and (any(process.offset_um) or process.drive_offset_V):
        (x, y), volts = process.offset_um, process.drive_offset_V
        table.add_row("correction in effect", f"head ({x:+.2f}, {y:+.2f}) µm, drive "
                                              f"{volts:+.3f} V")
    last = stats.last
    if last is not None and last.nozzles:
        table.add_row("nozzles watched", status_word(list(stats.latest.values())))
    for name, st in (process.summary() if process is not None else {}).items():
        table.add_row(f"{process.label}: {name}",
                      f"{st['mean']:+.4g} ± {st['std']:.3g} (trend "
                      f"{st['trend_per_1000']:+.2g}/1000)")
    for nozzle, text in nozzle_lines(process):
        table.add_row(f"nozzle {nozzle}", text)
    for kind, n in sorted(stats.events.items()):
        table.add_row(f"events: {kind}", str(n))
    for worker in dispatcher.workers if dispatcher else ():
        w = worker.stats
        pending = worker.outbox.pending(worker.name)
        table.add_row(f"target {worker.name}",
                      f"{w.delivered} delivered, {pending} pending, {w.failures} failed attempts"
                      + (f", {w.overflow} overflowed" if w.overflow else "")
                      + ("" if w.link_up else ", link down"))
    table.add_row("record", f"{record_path}: {record_note}" if record_note else str(record_path))
    console.print(status_text(stats), highlight=False, soft_wrap=True)
    console.print(table)


def nozzle_lines(process) -> list[tuple[str, str]]:
    """A head's monitored nozzles, one line each: fault, mean speed and landing error, volume
    since the baseline (none for a rig of one nozzle, or a head without a process section)."""
    processes = getattr(process, "processes", None) or {}
    lines = []
    for nozzle, p in processes.items():
        st = p.summary()
        parts = [process.fault(nozzle) or "ok"]
        if "speed_m_s" in st:
            parts.append(f"speed {st['speed_m_s']['mean']:.3f} ± {st['speed_m_s']['std']:.3f} "
                         "m/s")
        if "landing_error_x_um" in st:
            parts.append(f"landing error ({st['landing_error_x_um']['mean']:+.2f}, "
                         f"{st['landing_error_y_um']['mean']:+.2f}) µm")
        if "volume_pl" in st:
            parts.append(f"volume {st['volume_pl']['mean']:.2f} pL")
        lines.append((nozzle, ", ".join(parts)))
    return lines


@contextlib.contextmanager
def progress_bar(console: Console, label: str):
    """Yields ``advance(done, total)``; quiet when stderr is not a terminal."""
    if not console.is_terminal:
        yield lambda done, total: None
        return
    with Progress(TextColumn(label), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  console=console, transient=True) as progress:
        task = progress.add_task(label, total=None)

        def advance(done: int, total: int) -> None:
            progress.update(task, completed=done, total=total)

        yield advance
