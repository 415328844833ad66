name: plaster
doc: Rough off-white plaster/stone with deep round holes - deep shadows and interreflection.
kind: plaster
params: {roughness_mm: 0.15, hole_fraction: 0.12, hole_radius_mm: 2.5, hole_depth_mm: 4.0, seed: 1}
bsdfs:
  - {type: diffuse, reflectance: {type: rgb, value: [0.72, 0.68, 0.60]}}
