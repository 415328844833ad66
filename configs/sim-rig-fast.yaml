# Quick simulated runs: configs/sim-rig.yaml with the planar stand-in renderer (analytic, no
# Mitsuba) and a small 128x96 camera, as fast as the host allows (time_scale 1e7: rig time costs
# no wall-clock time). For tests, demos and trying the whole chain in minutes:
#   btfrig measure configs/sim-rig-fast.yaml --sampling h1 --out /tmp/fast
# Simulated reference rig: fixed lamp, camera on a circular rail, 3-joint sample positioner.
# Every device is simulated (no hardware needed). Units: deg, mm, s, m as the field names say.
rig:
  name: sim-reference
  topology: reference
  min_separation_deg: 8.0      # the camera would block the lamp closer than this
  devices:
    rail_ctl: {type: grbl, simulate: true, port: null, baudrate: 115200}
    servos: {type: dynamixel, simulate: true, port: null, baudrate: 1000000, protocol: 2.0}
    lamp: {type: lamp, simulate: true, port: null, baudrate: 9600}
    cam: {type: camera, simulate: true, port: null}
  axes:
    rail:  # stepper behind GRBL; GRBL's X axis configured in degrees ($100 steps/deg)
      {kind: rotary, device: rail_ctl, channel: X, limits_deg: [-175, 175],
       max_speed_deg_s: 15.0, accel_deg_s2: 30.0, settle_s: 0.3, tolerance: 0.05}
    yaw:   # positioner base, about world z
      {kind: rotary, device: servos, channel: 1, limits_deg: [-180, 180],
       max_speed_deg_s: 60.0, accel_deg_s2: 120.0, settle_s: 0.2, tolerance: 0.1}
    tilt:  # tilts the sample normal away from world +z
      {kind: rotary, device: servos, channel: 2, limits_deg: [-10, 180],
       max_speed_deg_s: 60.0, accel_deg_s2: 120.0, settle_s: 0.2, tolerance: 0.1}
    roll:  # spins the sample about its own normal
      {kind: rotary, device: servos, channel: 3, limits_deg: [-180, 180],
       max_speed_deg_s: 60.0, accel_deg_s2: 120.0, settle_s: 0.2, tolerance: 0.1}
  holder:
    rim_height_mm: 2.0
    rim_half_size_mm: 90.0
    rim_thickness_mm: 5.0
    max_hidden_fraction: 0.02
    max_theta_deg: 89.0
  reference:
    rail_axis: rail
    positioner_axes: [yaw, tilt, roll]
    rail_radius_m: 1.0
    rail_height_m: 0.0
    rail_zero_azimuth_deg: 0.0     # rail 0 puts the camera on +x, in front of the lamp
    lamp_position_m: [2.0, 0.0, 0.0]
    lamp_aim_m: [0.0, 0.0, 0.0]

camera:
  model: simulated 128x96
  width: 128
  height: 96
  intrinsics: {fx: 416.7, fy: 416.7, cx: 63.5, cy: 47.5}   # sim-rig.yaml's lens at 1/4 the pixels
  distortion: {k1: -0.04, k2: 0.01, p1: 0.0, p2: 0.0, k3: 0.0}
  sensor: {bayer_pattern: RGGB, bit_depth: 12, black_level: 256, white_level: 4095, pixel_pitch_um: 5.9}
  exposure_range_s: [1.0e-4, 30.0]
  gain_range: [1.0, 16.0]
  transfer_time_s: 1.5
  trigger_latency_s: 0.05

sim:
  time_scale: 1.0e7
  seed: 0
  renderer: planar
  material: corduroy
  positioning_error: {settle_deg: 0.05, error_deg: 0.02, offset_deg: 0.1, noise_deg: 0.02}
