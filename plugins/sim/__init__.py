"""The simulated rig: stage, strobe and camera modelled physically, so dropwatch runs without
hardware.

- :mod:`.optics` — pinhole cameras, the mirror plane, the virtual camera, thin-lens defocus,
  the lens's radial distortion (``camera.distortion_corner_px``, off by default).
- :mod:`.flight` — where a droplet is at the strobe delay; jetting faults.
- :mod:`.render` — one frame from a scene description: backlight, blur, nozzle, noise.
- :mod:`.crlb` — Cramér–Rao bound of the droplet position at the rig's noise
  (``SimCamera.position_crlb(point_um)``).
- :mod:`.world` — the state the three plugins share (``context.shared["sim.world"]``).
- :mod:`.settings`, :mod:`.devices`, :mod:`.plugin` — YAML settings, role objects, hooks.

Each frame's ``truth`` holds the exact droplet position and image centres; for any other world
point use ``SimCamera.centres_px(point_um)`` or ``world_for(context).rig.centres_px(point_um)``.
"""
