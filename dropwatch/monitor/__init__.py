"""Monitor: the live loop and the rig it runs on.

What belongs here: building a rig from the plugins a config names, the stage-driven calibration
procedure, locating a droplet from one frame (detection guarded against plugin faults, then
triangulation), tracking windows, tolerance checks, alarm delivery (the fan-out through the
outbox, and one thread per target), correction delivery (each correction planned, numbered,
applied once and counted only when confirmed), the named failpoints crash tests kill dropwatch
at, and the monitoring loop that wires them: strobe, grab, detect, locate, velocity,
size, tolerances, process, record, alarms (the size itself is ``sizing``'s; the loop's switch
for it and its fault wall are here). On a head of many nozzles, the loop's part
for its monitored nozzles: which fire in each cycle, where the stage parks for them, one
droplet per fired nozzle matched across the views and traced back to it. Beside the loop:
the drop-formation sweep that steps the strobe delay and the drive voltage on the rig.

May import: the contracts, the plugin host, ``geometry``, ``head``, ``process``, ``sizing``
and ``storage``. Nothing from ``offline``, ``evaluation`` or ``cli``.
"""
