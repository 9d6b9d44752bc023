# Variant of sim.yaml for drop formation and size: a 100 pL droplet whose volume follows the
# drive, joined to the nozzle by a tail until it breaks off at 120 µs, then oscillating between
# prolate and oblate as it settles to a sphere, trailed by one 4 pL satellite slower than it
# (it falls behind: 102 µm at 400 µs, 147 µm at 700 µs). Step the delay from 0 to ~800 µs to
# film the formation. Every plugin section takes its defaults (`dropwatch plugins --settings`
# lists them); set only what differs.
rig:
  name: sim-formation-45   # calibrations record this name and are checked against it
  seed: 1                  # simulating plugins draw their noise from this seed

scene:
  polarity: dark           # backlit shadowgraph: dark droplet on a bright ground
  views:                   # [x, y, w, h] in pixels: direct view left, mirror view right
    real: [0, 0, 320, 480]
    mirror: [320, 0, 320, 480]

stage:
  type: sim                # simulated stepper XYZ stage with backlash
strobe:
  type: sim                # simulated jetting and LED timing (drive voltage, faults)
  position_jitter_um: 0.25 # droplet-to-droplet scatter per axis (the paper's R&R: σ ≈ 0.26 µm)
  droplet_volume_pl: 100   # at the reference 42 V (a 57.6 µm sphere)
  volume_per_volt_pl: 3    # +3 pL per volt of drive (and +0.05 m/s, the default)
  break_off_us: 120        # before it a tail joins the droplet to the nozzle tip
  ligament_diameter_um: 12
  droplet_aspect: 1.0      # a sphere at rest ...
  aspect_amplitude: 0.25   # ... oscillating ±25 % just after break-off
  oscillation_period_us: 60
  oscillation_decay_us: 80
  satellite_probability: 1.0
  satellite_count: 1
  satellite_volume_pl: 4   # a 19.7 µm satellite
  satellite_gap_um: 60     # behind the droplet's centre at break-off
  satellite_speed_ratio: 0.85  # slower than the droplet: it falls behind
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

record:
  path: dropwatch-run.sqlite
