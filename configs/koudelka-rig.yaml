# Koudelka-style rig (simulated): fixed camera, lamp on a 2-axis arm, sample on a pan/tilt positioner.
rig:
  name: sim-koudelka
  topology: koudelka
  min_separation_deg: 8.0      # the arm's lamp would block the camera closer than this
  devices:
    arm: {type: dynamixel, simulate: true, port: null, baudrate: 1000000, protocol: 2.0}
    positioner: {type: dynamixel, simulate: true, port: null, baudrate: 1000000, protocol: 2.0}
    lamp: {type: lamp, simulate: true, port: null, baudrate: 9600}
    cam: {type: camera, simulate: true, port: null}
  axes:
    lamp_az:  # arm base, about world z from +x (the camera)
      {kind: rotary, device: arm, channel: 1, limits_deg: [-180, 180],
       max_speed_deg_s: 45.0, accel_deg_s2: 90.0, settle_s: 0.3}
    lamp_el:  # arm elbow, elevation above the horizontal
      {kind: rotary, device: arm, channel: 2, limits_deg: [-90, 90],
       max_speed_deg_s: 45.0, accel_deg_s2: 90.0, settle_s: 0.3}
    pan:      # positioner, about world z
      {kind: rotary, device: positioner, channel: 1, limits_deg: [-90, 90],
       max_speed_deg_s: 60.0, accel_deg_s2: 120.0, settle_s: 0.2}
    tilt:     # positioner, about world y after pan
      {kind: rotary, device: positioner, channel: 2, limits_deg: [-90, 90],
       max_speed_deg_s: 60.0, accel_deg_s2: 120.0, settle_s: 0.2}
  holder: {rim_height_mm: 2.0, rim_half_size_mm: 90.0, rim_thickness_mm: 5.0, max_hidden_fraction: 0.02, max_theta_deg: 89.0}
  koudelka:
    arm_axes: [lamp_az, lamp_el]
    positioner_axes: [pan, tilt]
    arm_radius_m: 1.0
    camera_distance_m: 1.0

camera:
  model: simulated 512x384
  width: 512
  height: 384
  intrinsics: {fx: 1666.7, fy: 1666.7, cx: 255.5, cy: 191.5}
  distortion: {k1: -0.04, k2: 0.01, p1: 0.0, p2: 0.0, k3: 0.0}
  transfer_time_s: 1.5
