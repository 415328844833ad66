name: corduroy
doc: Ridged fabric (wine-red corduroy); rounded wales along y with narrow grooves - strong view-dependent occlusion.
kind: corduroy
params: {period_mm: 4.0, depth_mm: 1.5, groove_mm: 0.6}
bsdfs:
  - {type: principled, base_color: {type: rgb, value: [0.35, 0.04, 0.06]}, roughness: 0.9, sheen: 0.8, specular: 0.3}
