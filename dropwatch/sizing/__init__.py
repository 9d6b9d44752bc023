"""Sizing: a droplet's size and formation measured from a frame's pixels.

What belongs here: one view's silhouette (the blur-aware fit, its blurred-ellipse model, and the
moments the hot path uses), a droplet's size from both views at its triangulated position (the
fitted size :mod:`.fitted_size` that the offline commands use, and :mod:`.droplet_sizer`, the
loop's per-droplet size within the hot path's budget), and its formation in one frame
(satellites found, paired, placed and sized; attachment to the nozzle and the ligament's
length). Pure functions of arrays and calibrations (the loop's sizer keeps what its last fit
measured); nothing here talks to a device or a file. Formation across delays (merges before
landing, break-off) is in ``process``, beside the landing prediction it uses.

May import: the contracts and ``geometry``. Nothing from ``process`` or above.
"""
