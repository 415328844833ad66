# Dome (simulated): 151 fixed cameras on a hemisphere (the Bonn Dome I directions), a flash beside
# each; a shot selects one camera and one lamp, and all cameras can capture one lamp in parallel.
rig:
  name: sim-dome
  topology: dome
  min_separation_deg: 0.0      # the flash sits beside the lens: view == light is a real shot here
  devices:
    cameras: {type: camera, simulate: true, port: null}
    flashes: {type: lamp, simulate: true, port: null, baudrate: 115200, options: {warmup_s: 0.0}}  # flashes: no warm-up
  axes:
    camera: {kind: selector, device: cameras, channel: 0, count: 151, switch_time_s: 0.0, settle_s: 0.0}
    lamp:   {kind: selector, device: flashes, channel: 0, count: 151, switch_time_s: 0.05, settle_s: 0.0}
  holder: {rim_height_mm: 2.0, rim_half_size_mm: 90.0, rim_thickness_mm: 5.0, max_hidden_fraction: 0.02, max_theta_deg: 89.0}
  dome:
    sampling: dome151
    radius_m: 0.65
    camera_axis: camera
    lamp_axis: lamp
    match_tolerance_deg: 0.01

camera:
  model: simulated dome camera 512x384
  width: 512
  height: 384
  intrinsics: {fx: 1083.4, fy: 1083.4, cx: 255.5, cy: 191.5}   # 18 cm plate ~ 300 px at 0.65 m
  transfer_time_s: 1.5
  parallel_transfers: 0        # every camera downloads over its own link (the seed gives no transfer figures)

acquisition:
  sampling: dome151            # the dome reaches only its own 151 directions
