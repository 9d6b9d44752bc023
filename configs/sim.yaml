# The embedded default rig: a simulated backlit catadioptric drop watcher.
# `dropwatch run` with no CONFIG uses this file. Every plugin section takes its defaults
# (`dropwatch plugins --settings` lists them); set only what differs.
rig:
  name: sim-backlit-45     # calibrations record this name and are checked against it
  seed: 1                  # simulating plugins draw their noise from this seed

scene:
  polarity: dark           # backlit shadowgraph: dark droplet on a bright ground
  views:                   # [x, y, w, h] in pixels: direct view left, mirror view right
    real: [0, 0, 320, 480]
    mirror: [320, 0, 320, 480]

# The simulated error sources are on at realistic levels: the stage's 2 µm backlash and 0.1 µm
# positioning error (its defaults), droplet-to-droplet jitter, a mildly distorting lens,
# vignetting, shot and read noise (the camera's defaults).
stage:
  type: sim                # simulated stepper XYZ stage with backlash
strobe:
  type: sim                # simulated jetting and LED timing (drive voltage, faults)
  position_jitter_um: 0.25 # droplet-to-droplet scatter per axis (the paper's R&R: σ ≈ 0.26 µm)
camera:
  type: sim                # simulated 640x480 camera, lens and 45° mirror
  distortion_corner_px: 2.0  # radial lens distortion: 2 px of pincushion at the frame corner
detector:
  type: paper              # Gaussian filter, 50 % threshold, subpixel centroid

alarms:
  - type: log

calibration:
  cube_um: 400             # the paper's 27-point cube
  centre_um: [0, 0, 0]
  frames_per_point: 3
  approach_um: 20
  delay_us: 400

monitor:
  delays_us: [400, 700]
  pulse_width_us: 2
  trigger: fire
  tolerance:
    box_um: {x: [-150, 150], y: [-150, 150], z: [-150, 150]}
    speed_m_s: [0.8, 1.2]

# Where each droplet lands on the substrate, and the control charts that watch it; the first 20
# subgroups of 10 cycles set the target and the charts' limits. Add a `correction:` section to
# close the loop (configs/sim-closed-loop.yaml does).
process:
  standoff_um: 1000        # the substrate 1 mm below the nozzle tip
  landing_tolerance_um: 10

record:
  path: dropwatch-run.sqlite
