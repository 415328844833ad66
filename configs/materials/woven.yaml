name: woven
doc: Plain-weave fabric with two thread colours (warp blue, weft ochre) - fine self-shadowing, anisotropic highlights.
kind: woven
params: {pitch_mm: 2.5, thread_mm: 1.1, lift_mm: 0.35}
bsdfs:
  - {type: principled, base_color: {type: rgb, value: [0.05, 0.10, 0.40]}, roughness: 0.45, anisotropic: 0.8, specular: 0.5}
  - {type: principled, base_color: {type: rgb, value: [0.60, 0.42, 0.10]}, roughness: 0.45, anisotropic: 0.8, specular: 0.5}
