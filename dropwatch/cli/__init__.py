"""The command line: one module per group of commands, each a thin wiring of the rooms below.

What belongs here: argument parsing, the console (status line, progress bars, the end-of-run
summary), and the commands ``run``, ``plugins``, ``simulate``, ``calibrate``, ``detect``,
``measure`` and ``evaluate``, and how a command ends on SIGINT and SIGTERM (``interrupts``).
Exit status: 0 done; 1 the run failed at run time; 2 bad input, reported as one line on stderr;
130 and 143 stopped by SIGINT and SIGTERM.

May import: everything in the core. Nothing in the core imports it.
"""

from dropwatch.cli.main import main

__all__ = ["main"]
