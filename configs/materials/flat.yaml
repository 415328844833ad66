name: flat
doc: Flat Lambertian test material (ground-truth consistency checks); albedo 0.5, spectrally flat.
kind: flat
bsdfs:
  - {type: diffuse, reflectance: {type: spectrum, value: 0.5}}
