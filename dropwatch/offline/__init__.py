"""Offline work: recorded datasets measured, detected, calibrated or recorded, on worker processes.

What belongs here: recording a dataset from a (simulated) rig, replaying a dataset through the
replay plugins to calibrate, detect and measure it, and the worker pool that spreads that work
over processes (``--jobs``) with results in submission order.

May import: the contracts, the plugin host, ``geometry``, ``storage``, ``process`` and
``monitor``. Nothing from ``evaluation`` or ``cli``.
"""
