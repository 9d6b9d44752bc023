"""The calibration a command works with: the file ``--calibration`` names, checked against the
rig, or a fresh one made on the rig first (with a progress bar), saved where asked. Shared by
``dropwatch sweep`` and ``dropwatch survey``."""

from __future__ import annotations

from pathlib import Path

from rich.console import Console

from dropwatch.cli.console import progress_bar
from dropwatch.geometry import calibration as cal_mod
from dropwatch.monitor.calibration_procedure import calibrate_rig


def rig_calibration(rig, config, console: Console, path: str | Path | None = None, *,
                    save_to: str | Path | None = None) -> cal_mod.Calibration:
    """The calibration in ``path`` (a one-line CalibrationError when it is not this rig's), or,
    when None, the rig calibrated now and saved to ``save_to`` (when given)."""
    section = config.core
    if path:
        cal = cal_mod.load_calibration(path)
        cal_mod.check_rig(cal, section.rig.name, config.rig_fingerprint(), str(path))
        return cal
    with progress_bar(console, "calibrating") as advance:
        cal = calibrate_rig(rig, config, progress=advance)
    if save_to is not None:
        cal_mod.save_calibration(cal, save_to)
    return cal
