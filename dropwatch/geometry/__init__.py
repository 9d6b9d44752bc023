"""Geometry: from image points to positions in the printer's frame, and back.

What belongs here: the projective geometry of the catadioptric pair (the paper's DLT, Eq. 8-9,
triangulation, Eq. 10, and velocity, Eq. 11), the correspondence of many droplets' two views
(the epipolar gate with a nozzle-row prior), the non-linear refinement and lens terms, the
mirror-constrained model, their compiled kernels, the droplet's size (each view's local scale
and the volume of two silhouettes), and the calibration that fits them to
stage-driven targets and reads and writes the calibration file. Everything here is a pure
function of arrays (the calibration file aside): no rig, no plugins, no clock.

May import: the contracts (``dropwatch.types``, ``units``, ``validation``) and numpy, scipy and
numba. Nothing from ``monitor``, ``process``, ``storage`` or above.
"""
