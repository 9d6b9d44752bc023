"""Storage: what dropwatch writes to disk and reads back.

What belongs here: the run's record (SQLite, every droplet and cycle), the alarm outbox that
keeps undelivered events across restarts, the correction ledger beside it (what each printer
holds because of dropwatch, and the correction in doubt), the owner lock that keeps a second
dropwatch off them and the errors and health their writers report (``faults``), the
recorded-dataset format (manifest and ``dataset.yaml``; the frame files, checked before they are
decoded, in ``frame_files`` and ``frame_headers``), the checks of paths before they are read or
written (``paths``), ``partial_files`` (output renamed into place only when complete, or left
under a name that says it is partial), and the report files (JSON, PNG, self-contained HTML)
that ``run --report`` and ``evaluate`` write. Formats and their readers and writers only: no
monitoring logic.

May import: the contracts (``dropwatch.types``, ``validation``). Nothing from ``geometry``,
``process``, ``monitor`` or above.
"""
