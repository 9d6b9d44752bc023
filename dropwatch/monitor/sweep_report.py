"""The files of a sweep: ``sweep.csv`` (one row per step, units in the column names),
``filmstrip.png`` (the drop-formation filmstrip) and ``sweep.html`` (self-contained: its plots
and the filmstrip embedded as PNG data URIs). Each file is made in memory, then written under a
temporary name and renamed when whole, ``sweep.html`` last.
"""

from __future__ import annotations

import html
import math
from pathlib import Path
from typing import Sequence

import numpy as np
from matplotlib.figure import Figure

from dropwatch.monitor.sweep import COLUMNS, SweepResult
from dropwatch.storage.partial_files import write_bytes_whole, write_text_whole
from dropwatch.storage.report_files import embedded_png, html_page, html_table, png, rows_csv

SWEEP_FILES = ("sweep.html", "sweep.csv", "filmstrip.png")


def csv_text(rows: Sequence[dict]) -> str:
    return rows_csv(rows, COLUMNS)


def _series(rows, x: str, y: str):
    pts = [(r.get(x), r.get(y)) for r in rows]
    pts = [(float(a), float(b)) for a, b in pts if a is not None and b is not None
           and math.isfinite(float(a)) and math.isfinite(float(b))]
    return [p[0] for p in pts], [p[1] for p in pts]


def plot_rows(rows, x: str, xlabel: str, panels, marks=()) -> Figure:
    """A column of panels of ``rows``' figures against ``x``: ``panels`` (column, label)."""
    fig = Figure(figsize=(7.0, 1.9 * len(panels)))
    axes = fig.subplots(len(panels), 1, sharex=True, squeeze=False)[:, 0]
    for ax, (col, label) in zip(axes, panels):
        xs, ys = _series(rows, x, col)
        ax.plot(xs, ys, "o-", ms=4)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.ticklabel_format(axis="y", useOffset=False)
        for at, text in marks:
            ax.axvline(at, color="tab:red", lw=1, ls="--", label=text)
        if not xs:
            ax.text(0.5, 0.5, "not measured", ha="center", va="center",
                    transform=ax.transAxes)
    axes[-1].set_xlabel(xlabel)
    if marks:
        axes[0].legend(loc="best", fontsize=8)
    fig.tight_layout()
    return fig


def write_sweep(result: SweepResult, filmstrip_png: bytes | None, out_dir: str | Path,
                meta: dict) -> Path:
    """Write the sweep's files into ``out_dir``; returns the HTML page's path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    delay = [r for r in result.rows if r["sweep"] == "delay"]
    drive = [r for r in result.rows if r["sweep"] == "drive"]
    ref = result.reference
    parts = [f"<h1>dropwatch sweep: {html.escape(str(meta.get('rig', '')))}</h1>",
             f"<p>{html.escape(str(meta.get('config', '')))} — "
             f"{html.escape(str(meta.get('created', '')))}</p>",
             f"<p>Reference flight at the monitor delays: speed "
             f"{float(np.linalg.norm(ref.velocity_m_s)):.4g} m/s, landing "
             f"{ref.landing_us:.4g} µs after the pulse (stand-off "
             f"{html.escape(str(meta.get('standoff_um', '')))} µm).</p>"]
    if delay:
        b = result.break_off
        said = (f"break-off at {b.break_off_us:.4g} ± {b.uncertainty_us:.3g} µs"
                if b is not None and math.isfinite(b.break_off_us)
                else html.escape(getattr(b, "why", "") or "break-off not measured"))
        parts.append(f"<h2>Against the strobe delay</h2><p>{said}.</p>")
        if filmstrip_png:
            parts.append(embedded_png(filmstrip_png, "drop-formation filmstrip (real | mirror "
                                                     "per delay)"))
        marks = ([(b.break_off_us, "break-off")] if b is not None
                 and math.isfinite(b.break_off_us) else [])
        fig = plot_rows(delay, "delay_us", "strobe delay (µs)", [
            ("speed_m_s", "speed (m/s)"), ("ligament_length_um", "ligament (µm)"),
            ("satellites", "satellites"), ("volume_pl", "volume (pl)")], marks)
        parts.append(embedded_png(png(fig), "formation against the delay"))
    if drive:
        parts.append("<h2>Against the drive voltage: the jetting window</h2>")
        fig = plot_rows(drive, "drive_voltage_V", "drive voltage (V)", [
            ("speed_m_s", "speed (m/s)"), ("volume_pl", "volume (pl)"),
            ("satellites", "satellites"), ("satellites_merging", "merging before landing")])
        parts.append(embedded_png(png(fig), "jetting window"))
    parts.append(f"<h2>Every step</h2>{html_table(result.rows, COLUMNS)}")
    page = html_page("dropwatch sweep", parts)
    write_text_whole(out / "sweep.csv", csv_text(result.rows))
    if filmstrip_png:
        write_bytes_whole(out / "filmstrip.png", filmstrip_png)
    path = out / "sweep.html"
    write_text_whole(path, page)
    return path
