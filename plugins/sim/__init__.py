"""The simulated rig: stage, strobe and camera modelled physically, so dropwatch runs without
hardware.

- :mod:`.optics` — pinhole cameras, the mirror plane, the virtual camera, thin-lens defocus,
  the lens's radial distortion (``camera.distortion_corner_px``, off by default).
- :mod:`.flight` — where a droplet is at the strobe delay; jetting faults.
- :mod:`.head` — a head of many nozzles (the config's ``head``): each nozzle's own speed,
  angle and volume, the firing pattern (``select_nozzles``), planted dead, weak and
  misdirected nozzles, crosstalk; ``SimHeadStrobe.nozzle_truth()`` is what a survey should find.
- :mod:`.scene` — what one flash shows (capillaries, droplets) and its ``Frame.truth``.
- :mod:`.render` — one frame from a scene description: backlight, blur, nozzle, noise.
- :mod:`.crlb` — Cramér–Rao bound of the droplet position at the rig's noise
  (``SimCamera.position_crlb(point_um)``).
- :mod:`.world` — the state the three plugins share (``context.shared["sim.world"]``).
- :mod:`.settings`, :mod:`.devices`, :mod:`.plugin` — YAML settings, role objects, hooks.

Each frame's ``truth`` holds the exact droplet position and image centres (on a head, per fired
nozzle in ``truth["nozzles"]``); for any other world
point use ``SimCamera.centres_px(point_um)`` or ``world_for(context).rig.centres_px(point_um)``.
"""
