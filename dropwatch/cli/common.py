"""What every command shares: the exit statuses and the errors that mean bad input.

Exit status: 0 done; 1 the run failed at run time; 2 bad input (config, calibration, dataset,
arguments, a record or outbox that cannot be used), reported as one line on stderr.
"""

from __future__ import annotations

import argparse
import math

from dropwatch.config import ConfigError
from dropwatch.geometry.calibration import CalibrationError
from dropwatch.geometry.stereo import GeometryError
from dropwatch.monitor.rig import RigError
from dropwatch.plugin_host import PluginError
from dropwatch.storage.datasets import DatasetError
from dropwatch.storage.faults import StorageError

EXIT_RUNTIME = 1
EXIT_INPUT = 2

INPUT_ERRORS = (ConfigError, CalibrationError, DatasetError, GeometryError, PluginError, RigError,
                StorageError)


class NumberArg(argparse.Action):
    """A number option checked as it is parsed: ``kind`` int (a whole number) or float (finite),
    ``ge``/``gt`` its bounds. A bad one is a ConfigError, one line like every input error
    (argparse's own type errors print the usage too, and exit before the command runs)."""

    def __init__(self, *args, kind: type = int, ge: float | None = None, gt: float | None = None,
                 **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.kind, self.ge, self.gt = kind, ge, gt

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        what = "a whole number" if self.kind is int else "a finite number"
        if self.ge is not None:
            what += f" >= {self.ge}"
        if self.gt is not None:
            what += f" > {self.gt}"
        try:
            value = self.kind(values)
        except ValueError:
            value = None
        if value is None or (self.kind is float and not math.isfinite(value)) or \
                (self.ge is not None and value < self.ge) or \
                (self.gt is not None and value <= self.gt):
            raise ConfigError(f"{option_string}: {values!r} is invalid: must be {what}")
        setattr(namespace, self.dest, value)
