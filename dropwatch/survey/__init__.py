"""Survey: every nozzle of a head measured in turn, and the head-health map made of it.

What belongs here: the procedure that steps the head through its fields of view and fires each
firing pattern (:mod:`.procedure`), the per-nozzle measures of its droplets
(:mod:`.nozzle_measures`, pure), the verdict per nozzle (ok, dead, weak, misdirected:
:mod:`.head_health`, pure), the drive trims (:mod:`.trims`, pure), the resumable state
(:mod:`.state`) and the files a survey writes (:mod:`.report`, :mod:`.printer_files`).

May import: the contracts, ``geometry``, ``process``, ``sizing``, ``head``, ``monitor`` and
``storage``. Nothing from ``offline``, ``evaluation`` or ``cli``.
"""
