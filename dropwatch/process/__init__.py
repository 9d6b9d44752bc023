"""Process: a nozzle's droplets as a production process, and the corrections keeping it on target.

What belongs here: where a droplet lands (flight to the substrate, with its uncertainty), the
running statistics and control charts of each nozzle and how often the charts false-alarm, its
health (clogs, missing droplets), the controllers a correction policy is built from, the limits
every correction target obeys, the per-nozzle process the loop feeds once per cycle (and on a
head of many nozzles, one per monitored nozzle beside the head's, which corrects), the
run's process report read back from the record, and drop formation across strobe delays
(whether a satellite merges before landing, when the ligament breaks off). Pure computation
on what the loop hands it; the report reads the record.

May import: the contracts, ``geometry`` and ``storage``. Nothing from ``monitor`` or above.
"""
