# A bench rig: the aravis camera against Aravis's simulated GigE Vision camera on loopback
# (`arv-fake-gv-camera-0.8 -i 127.0.0.1`, Debian's aravis-tools), with the simulated stage and
# strobe standing in for the hardware that is absent. The fake's test pattern is a grey ramp
# with no droplet, so every detection is `none`; this rig exercises the camera path (GVCP
# control, GVSP frames, software trigger) end to end, not the measurement. Calibrating on it
# fails for the same reason: give `--calibration` a file made for this rig (README, "GenICam
# camera through Aravis").
rig:
  name: aravis-fake

scene:
  polarity: dark
  views:                   # inside the fake's 2048×2048 sensor
    real: [0, 0, 320, 480]
    mirror: [320, 0, 320, 480]

stage:
  type: sim
strobe:
  type: sim
camera:
  type: aravis
  camera_id: 127.0.0.1     # the fake listens on loopback
  trigger: software        # no strobe wired: a TriggerSoftware command per grab
  pixel_format: Mono8
  exposure_us: 10000
detector:
  type: fast               # finds nothing in the ramp quickly (paper: edge blobs, 0.3 s a frame)

alarms:
  - type: log

monitor:
  delays_us: [400, 700]
  grab_timeout_s: 2

record:
  path: dropwatch-aravis-fake.sqlite
