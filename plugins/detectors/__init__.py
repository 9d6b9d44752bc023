"""Droplet detectors: ``paper`` (the default: 50 % cut, centre of the cross-section), ``hough``
(the HoughCircles baseline), and ``weighted`` / ``fit`` (:mod:`.subpixel`: the paper detector with
an intensity-weighted centroid or a blurred-disk maximum-likelihood fit as the final centre).
:mod:`.blobs` holds the pure image steps they share."""
