"""Head: a print head of many nozzles, as the measurement sees it.

What belongs here: which nozzles one field of view holds and which fire together
(:mod:`.fields`), and which nozzle each located droplet came from. Pure functions of the head's
layout (:mod:`dropwatch.nozzles`) and of positions; the stage that steps between fields and the
strobe that fires a pattern are driven by the loop and the survey, never from here.

May import: the contracts, ``geometry`` and ``process``. Nothing from ``monitor`` or above.
"""
