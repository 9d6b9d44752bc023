# The simulated rig with a print head of many nozzles (issue 17): configs/sim.yaml's rig with a
# `head:` of two staggered rows of 32 nozzles at 180 dpi, and a few bad nozzles planted in the
# simulated head for `dropwatch survey` to find. `dropwatch run` monitors the head's first field
# (A1–A6; head.monitor_nozzles chooses others), its two firing patterns in turn.
rig:
  name: sim-head-45        # calibrations record this name and are checked against it
  seed: 1                  # simulating plugins draw their noise (and each nozzle's spread) here

scene:
  polarity: dark           # backlit shadowgraph: dark droplet on a bright ground
  views:                   # [x, y, w, h] in pixels: direct view left, mirror view right
    real: [0, 0, 320, 480]
    mirror: [320, 0, 320, 480]

# Two rows of 32 nozzles, 141.1 µm apart (180 dpi), along 45° in the stage's XY plane, so that
# each view (the direct one sees X, the mirror one −Y) sees neighbours 100 µm ≈ 40 px apart.
# Row B lies 848.5 µm behind row A and is staggered by half a pitch (70.7 µm along the row):
# together the head prints 360 dpi. A field holds one row's nozzles within field_span_um:
# 6 nozzles (5 pitches, 500 µm in X and in Y ≈ 200 px), their droplets ≥ 40 px inside both views.
head:
  rows:
    - {name: A, count: 32, pitch_um: 141.1, direction_deg: 45}
    - {name: B, count: 32, pitch_um: 141.1, direction_deg: 45, offset_um: [-550, 650, 0]}
  fire_every: 2            # odd, then even nozzles of a field: no neighbour jets beside another
  field_span_um: 720

stage:
  type: sim                # simulated stepper XYZ stage with backlash; ±25 mm reach every field
strobe:
  type: sim                # simulated head and LED timing (drive voltage, faults)
  position_jitter_um: 0.25 # droplet-to-droplet scatter per axis (the paper's R&R: σ ≈ 0.26 µm)
  # Each nozzle's own character, drawn once from the seed: realistic nozzle-to-nozzle spreads.
  nozzle_speed_spread_m_s: 0.01
  nozzle_angle_spread_deg: 0.05
  nozzle_volume_spread: 0.01
  crosstalk_speed_m_s: -0.005  # a fired neighbour's pulse slows a nozzle by 5 mm/s
  # Planted for the survey to find (and nothing else):
  dead_nozzles: [A9, B20]
  weak_nozzles: {A14: 0.75, B5: 0.75}          # speed and volume × 0.75
  misdirected_nozzles: {A22: [1.5, 0.0], B27: [0.0, -1.5]}  # extra tilt, degrees
camera:
  type: sim                # simulated 640x480 camera, lens and 45° mirror
  distortion_corner_px: 2.0  # radial lens distortion: 2 px of pincushion at the frame corner
detector:
  type: fast               # finds every droplet of a view (many nozzles jetting at once)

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

process:
  standoff_um: 1000        # the substrate 1 mm below the nozzle plate
  landing_tolerance_um: 10

record:
  path: dropwatch-run.sqlite
