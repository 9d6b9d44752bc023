"""Droplet detectors: ``paper`` (the default: 50 % cut, centre of the cross-section), ``hough``
(the HoughCircles baseline), ``weighted`` / ``fit`` (:mod:`.subpixel`: the paper detector with
an intensity-weighted centroid or a blurred-disk maximum-likelihood fit as the final centre) and
``fast`` (the tracking hot path, :mod:`.fast_window` compiled).

What they share: :mod:`.blobs` (background, contrast, blobs, centroids), :mod:`.shapes` (the
droplet's shape in a region as real frames draw it: lensing spot, ligament, touching satellite,
the view's border), :mod:`.sizes` (droplet sizes in µm to pixels at the rig's scale),
:mod:`.coarse_search` (large views searched reduced first) and :mod:`.per_view` (a detector
reports, never raises)."""
