"""What every command shares: the exit statuses and the errors that mean bad input.

Exit status: 0 done; 1 the run failed at run time; 2 bad input (config, calibration, dataset,
arguments, a record or outbox that cannot be used), reported as one line on stderr.
"""

from __future__ import annotations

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
