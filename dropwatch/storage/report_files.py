"""A report's sections and their files: ``report.json`` (every figure), one PNG per plot, and
``report.html`` (self-contained: the plots are embedded, so the file can be mailed or archived
alone). Written by ``dropwatch evaluate`` and ``dropwatch run --report``.

Every file is made in memory first (rendering the plots is the slow part), then each is
written under a temporary name and renamed when whole (:mod:`.partial_files`), ``report.html``
last: a report cut short (Ctrl-C, SIGTERM) leaves no half-written file, and while it is made
the previous report's files stay as they were."""

from __future__ import annotations

import base64
import csv
import datetime as _dt
import html
import io
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import matplotlib
import numpy as np

from dropwatch.storage.paths import check_folder_output
from dropwatch.storage.partial_files import write_bytes_whole, write_text_whole

matplotlib.use("Agg")  # no display: the report is files

REPORT_FILES = ("report.html", "report.json")


@dataclass
class Table:
    title: str
    columns: list[str]
    rows: list[list[Any]]


@dataclass
class Section:
    """One section of the report. ``figures`` holds plain numbers (what report.json keeps);
    ``plots`` maps a file stem to a matplotlib Figure (or its PNG bytes, rendered where the
    section ran); ``notes`` are sentences for the reader."""

    key: str
    title: str
    figures: dict[str, Any] = field(default_factory=dict)
    tables: list[Table] = field(default_factory=list)
    plots: dict[str, Any] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    # Non-empty when the section could not be measured (e.g. velocity from a recorded dataset,
    # which holds no drive voltages): the reason, which the report shows instead of figures.
    unavailable: str = ""


def png(fig) -> bytes:
    """``fig`` as PNG bytes; a plot already rendered (bytes, from a worker process) as it is."""
    if isinstance(fig, bytes):
        return fig
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    return buf.getvalue()


def _cell(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return html.escape(str(value))


def csv_cell(value: Any) -> str:
    """A CSV cell: empty for None and NaN, ``true``/``false``, integers as integers, floats to
    6 significant digits."""
    if value is None:
        return ""
    if isinstance(value, (bool, np.bool_)):
        return str(bool(value)).lower()
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        return "" if not math.isfinite(value) else f"{float(value):.6g}"
    return str(value)


def rows_csv(rows: Sequence[dict], columns: Sequence[str]) -> str:
    """``rows`` (mappings) as CSV text with the header ``columns`` (other keys are left out)."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(columns), extrasaction="ignore", restval="")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: csv_cell(v) for k, v in row.items()})
    return buf.getvalue()


def embedded_png(data: bytes, alt: str) -> str:
    """An HTML figure holding the PNG ``data`` inline (a data URI), captioned ``alt``."""
    return (f"<figure><img alt='{html.escape(alt)}' src='data:image/png;base64,"
            f"{base64.b64encode(data).decode()}'><figcaption>{html.escape(alt)}</figcaption>"
            "</figure>")


def html_table(rows: Sequence[dict], columns: Sequence[str]) -> str:
    """``rows`` (mappings) as an HTML table of ``columns``, cells as :func:`csv_cell` has them."""
    head = "".join(f"<th>{html.escape(c)}</th>" for c in columns)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(csv_cell(r.get(c)))}</td>"
                                    for c in columns) + "</tr>" for r in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


PAGE_STYLE = ("body{font-family:sans-serif;max-width:80em;margin:auto}table{border-collapse:"
              "collapse;font-size:80%}td,th{border:1px solid #999;padding:2px 4px}"
              "img{max-width:100%}")


def html_page(title: str, parts: Sequence[str], style: str = "") -> str:
    """A self-contained page of the HTML ``parts``, in the commands' shared style."""
    return (f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}"
            f"</title><style>{PAGE_STYLE}{style}</style></head><body>{''.join(parts)}"
            "</body></html>")


def check_report_folder(out_dir: str | Path, what: str, also: tuple[str, ...] = ()) -> Path:
    """Raise StorageError (one line) now, before the work, if the report (and the files named
    in ``also``) cannot be written into ``out_dir``."""
    return check_folder_output(out_dir, what, REPORT_FILES + also)


def write_report(sections: Sequence[Section], out_dir: str | Path, meta: dict[str, Any]) -> Path:
    """Write the report into ``out_dir``; returns the HTML file's path."""
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    created = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    doc = {"created": created, **meta, "sections": {}}
    pngs: dict[str, bytes] = {}
    parts = [f"<h1>dropwatch evaluation: {html.escape(str(meta.get('rig', '')))}</h1>",
             f"<p>{html.escape(str(meta.get('config', '')))} — {created}"
             f"{' — quick mode' if meta.get('quick') else ''}</p>"]
    if meta.get("interrupted"):  # a run a signal stopped: said before any figure
        parts.append(f"<p><strong>{html.escape(str(meta['interrupted']))}</strong></p>")
    if meta.get("dataset"):
        parts.append(f"<p>measured from the recorded dataset "
                     f"{html.escape(str(meta['dataset']))}</p>")
    # Sections that could not be measured are listed with their reason, never silently dropped.
    unavailable = {s.key: s.unavailable for s in sections if s.unavailable}
    if unavailable:
        doc["unavailable"] = unavailable
        parts.append("<p>Not measured:</p><ul>" + "".join(
            f"<li><a href='#{k}'>{html.escape(k)}</a>: {html.escape(why)}</li>"
            for k, why in unavailable.items()) + "</ul>")
    for section in sections:
        doc["sections"][section.key] = {"title": section.title, "figures": section.figures,
                                        "tables": [t.__dict__ for t in section.tables],
                                        "notes": section.notes,
                                        "plots": [f"{section.key}-{n}.png" for n in section.plots]}
        parts.append(f"<h2 id='{section.key}'>{html.escape(section.title)}</h2>")
        if section.unavailable:
            doc["sections"][section.key]["unavailable"] = section.unavailable
            parts.append(f"<p><strong>Not measured:</strong> "
                         f"{html.escape(section.unavailable)}</p>")
        parts += [f"<p>{html.escape(n)}</p>" for n in section.notes]
        for table in section.tables:
            head = "".join(f"<th>{html.escape(c)}</th>" for c in table.columns)
            body = "".join("<tr>" + "".join(f"<td>{_cell(v)}</td>" for v in row) + "</tr>"
                           for row in table.rows)
            parts.append(f"<table><caption>{html.escape(table.title)}</caption><tr>{head}</tr>"
                         f"{body}</table>")
        for name, fig in section.plots.items():
            data = png(fig)
            pngs[f"{section.key}-{name}.png"] = data
            if not isinstance(fig, bytes):
                plt.close(fig)
            parts.append(f"<figure><img alt='{html.escape(name)}' src='data:image/png;base64,"
                         f"{base64.b64encode(data).decode()}'><figcaption>"
                         f"{html.escape(name)}</figcaption></figure>")
    text = json.dumps(doc, indent=2, default=float)
    style = ("body{font-family:sans-serif;max-width:60em;margin:auto}table{border-collapse:"
             "collapse;margin:1em 0}td,th{border:1px solid #999;padding:2px 6px;text-align:right}"
             "caption{font-weight:bold;text-align:left}img{max-width:100%}")
    page = (f"<!doctype html><html><head><meta charset='utf-8'><title>dropwatch evaluation"
            f"</title><style>{style}</style></head><body>{''.join(parts)}</body></html>")
    for name, data in pngs.items():
        write_bytes_whole(out / name, data)
    write_text_whole(out / "report.json", text)
    path = out / "report.html"
    write_text_whole(path, page)
    return path
