# Simulated reference rig at the seed's raw size: configs/sim-rig.yaml with the camera of the Bonn rig
# (Kodak DCS 760: 3032 x 2008 photosites of 9 um, 12 bit) behind an 80 mm lens, which puts the 180 mm holder
# on about 1600 px (80 % of the short side, as the 512 x 384 camera frames it). For benchmarks at the real
# pixel count (benchmarks/postprocess_speed.py, sim_noise_floor.py on subsets); tests and the demo keep
# the small camera. Every device is simulated. Units: deg, mm, s, m as the field names say.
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
  model: simulated Kodak DCS 760 (3032x2008, 80 mm lens)
  width: 3032
  height: 2008
  # f = 80 mm / 9 um = 8888.9 px: the 18 cm plate ~ 1600 px at 1.0 m; principal point at the centre.
  # The distortion coefficients are those of sim-rig.yaml (normalized image coordinates, so the same lens
  # character at a similar field of view: half-width 0.171 here, 0.154 there).
  intrinsics: {fx: 8888.9, fy: 8888.9, cx: 1515.5, cy: 1003.5}
  distortion: {k1: -0.04, k2: 0.01, p1: 0.0, p2: 0.0, k3: 0.0}
  sensor: {bayer_pattern: RGGB, bit_depth: 12, black_level: 256, white_level: 4095, pixel_pitch_um: 9.0}
  exposure_range_s: [1.0e-4, 30.0]
  gain_range: [1.0, 16.0]
  transfer_time_s: 1.5
  trigger_latency_s: 0.05

# The simulated devices and the Mitsuba camera (fields: btfrig/sim/schema.py, btfrig/sim/rig.py).
sim:
  # 1000 simulated s per wall-clock s: the ~3 h of rig time of an h2 run waits ~11 s; rendering
  # then sets the pace. Null or 1.0 = real time; --time-scale on the command line overrides.
  time_scale: 1000.0
  seed: 0
  renderer: mitsuba
  material: corduroy
  # schema defaults (btfrig/sim/schema.py): camera RGB, 8 spp multijitter, depth 3 - the cheapest setting whose
  # error in the normtextures stays under 10 % of the pipeline's own floor at 512 x 384 (benchmarks/sim_noise_floor.py).
  # For this camera benchmarks/sim_noise_floor_crops.py carries that rule over per pixel on film windows
  # (docs/full-job.md): its cheapest accepted setting at 3032 x 2008 is camera RGB 8 spp, depth 3 (44.81 dB against
  # the spectral depth-6 reference, bar 44.06 dB; 4 spp 43.70 dB and depth 2 40.06 dB are refused), about 19 CPU-s
  # a frame extrapolated from the windows.
  render: {spectral: false, rgb_mode: camera, spp: 8, sampler: multijitter, max_depth: 3, integrator: path, crop: true,
           resolution_scale: 1, mesh_texels_per_mm: 4.0, margin_px: 2, plate_texels_per_mm: 4.0}
  lamp: {spectrum: D65, irradiance: 1.0}
  sensor: {camera_model: "Nikon 5100 (NPL)", read_noise_e: 3.0}
  positioning_error: {settle_deg: 0.05, error_deg: 0.02, offset_deg: 0.1, noise_deg: 0.02}
acquisition:
  pose_check:
    # A pose check costs ~77 ms CPU (274 ms wall, loaded) per 512x384 frame, about what the simulator spends
    # rendering it (benchmarks/posecheck_cost.py: 24 lit frames, measure 24.8 s with the check off, 40.6 s
    # with it on every frame). Every 8th lit frame (and the last before each target or lamp change) catches
    # a stalled rail within 8 frames, which are then retaken. A real rig spends ~1.5 s per frame on the
    # camera download, so the default (every frame) costs it a few per cent.
    every_n: 8
