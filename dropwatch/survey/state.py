"""The survey's resumable state, ``survey-state.json`` in the output folder: what it was run with
(a key: the config's and the calibration's hashes and the droplets per pattern) and every
finished field's samples. Written whole after each field (a temporary name renamed into place:
an interrupt never leaves half a state), so a survey stopped anywhere resumes from its last
finished field.

The format: ``{"format": "dropwatch-survey-state", "version": 1, "key": {...},
"speed_per_volt_m_s": number or null, "fields": {"<field number>": {"<nozzle id>": [sample,
...]}}, "notes": {"<field number>": {"strays": n, "ambiguous_frames": n, "ambiguities":
[line, ...]}}}``, each sample a :meth:`.nozzle_measures.CycleSample.to_json` mapping.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dropwatch.storage.partial_files import write_text_whole
from dropwatch.survey.nozzle_measures import CycleSample

STATE_FILE = "survey-state.json"
FORMAT, VERSION = "dropwatch-survey-state", 1


class StateError(Exception):
    """A state file that cannot be read: one line naming it."""


def _digest(payload) -> str:
    text = json.dumps(payload, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def config_key(raw_config: dict) -> str:
    """The hash of the config as written: a changed config is a different survey."""
    return _digest(raw_config)


def calibration_key(cal) -> str:
    """The hash of what triangulation uses from a calibration: its projections and lenses."""
    return _digest({"P": np.asarray(cal.P, float).tolist(), "Q": np.asarray(cal.Q, float).tolist(),
                    "lens": {k: v.to_dict() for k, v in (cal.lens or {}).items()}})


@dataclass
class SurveyState:
    key: dict
    fields: dict[int, dict[str, list[CycleSample]]] = field(default_factory=dict)
    speed_per_volt_m_s: float | None = None
    notes: dict[int, dict] = field(default_factory=dict)  # per field: strays, ambiguities

    def to_json(self) -> dict:
        slope = self.speed_per_volt_m_s
        return {"format": FORMAT, "version": VERSION, "key": self.key,
                "speed_per_volt_m_s": slope if slope is not None and math.isfinite(slope)
                else None,
                "fields": {str(n): {noz: [s.to_json() for s in samples]
                                    for noz, samples in by_nozzle.items()}
                           for n, by_nozzle in sorted(self.fields.items())},
                "notes": {str(n): note for n, note in sorted(self.notes.items())}}

    def save(self, out_dir: str | Path) -> Path:
        path = Path(out_dir) / STATE_FILE
        write_text_whole(path, json.dumps(self.to_json(), allow_nan=False))
        return path


def load_state(out_dir: str | Path) -> SurveyState | None:
    """The state in ``out_dir`` (None when there is none); :class:`StateError` when the file
    is there but is not a survey state."""
    path = Path(out_dir) / STATE_FILE
    if not path.exists():
        return None
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        if doc.get("format") != FORMAT or doc.get("version") != VERSION:
            raise ValueError(f"not a {FORMAT} version {VERSION}")
        fields = {int(n): {noz: [CycleSample.from_json(s) for s in samples]
                           for noz, samples in by_nozzle.items()}
                  for n, by_nozzle in doc["fields"].items()}
        slope = doc.get("speed_per_volt_m_s")
        notes = {int(n): dict(note) for n, note in doc.get("notes", {}).items()}
        return SurveyState(dict(doc["key"]), fields, None if slope is None else float(slope),
                           notes)
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        raise StateError(f"{path}: cannot resume from it: {exc}") from None
