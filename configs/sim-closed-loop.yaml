# The simulated rig with the closed loop: a nozzle that drifts (thermally, 3 µm per thousand
# droplets in X) and whose drive voltage drops by 1 V after 2000 droplets, printed by a head
# scanning at 200 mm/s, so a slower droplet lands further along the scan.
# `dropwatch run configs/sim-closed-loop.yaml --cycles 3000 --report out/` shows the loop at work;
# remove the `correction` section to watch the same faults open loop.
rig:
  name: sim-backlit-45
  seed: 1

scene:
  polarity: dark
  views:
    real: [0, 0, 320, 480]
    mirror: [320, 0, 320, 480]

stage:
  type: sim
strobe:
  type: sim
  position_jitter_um: 0.25
  drift_um_per_1000: [3.0, 1.0, 0]   # slow thermal drift of the nozzle, µm per 1000 droplets
  drive_step_V: -1.0                 # the driver's output sags by 1 V ...
  drive_step_at_droplet: 2000        # ... from the 2000th droplet on
camera:
  type: sim
  distortion_corner_px: 2.0
detector:
  type: fast

alarms:
  - type: log
  - type: sim                        # the simulated printer applies the corrections

calibration:
  cube_um: 400
  centre_um: [0, 0, 0]

monitor:
  delays_us: [400, 700]
  tolerance:
    box_um: {x: [-150, 150], y: [-150, 150], z: [-150, 150]}
    speed_m_s: [0.8, 1.2]

process:
  standoff_um: 1000                  # substrate 1 mm below the nozzle tip
  droplet_diameter_um: 60            # Stokes air drag on the way down
  scan_velocity_mm_s: [200, 0]       # the head scans along X while it prints
  landing_tolerance_um: 5
  subgroup_cycles: 5
  baseline_subgroups: 20

correction:
  type: integral                     # the default policy; leave this section out: open loop
  max_step_um: 2
  max_offset_um: 50
  speed_gain: 0.8                    # the drive's sensitivity is known well: act firmly

record:
  path: dropwatch-run.sqlite
