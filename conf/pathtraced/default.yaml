# Path-traced validation twin (src/simulate/pathtraced, docs/pathtraced.md); used with renderer=pathtraced.
# render: PathTracedConfig (src/simulate/pathtraced/config.py), every key checked.
render:
  spp: 16                        # camera samples per pixel of each pattern render
  ambient_spp: 4
  max_depth: 4                   # path vertices: up to three bounces (interreflections)
  variant: auto                  # auto: llvm_ad_rgb where libLLVM works, else scalar_rgb
  metals: [Al, Cr, Cu, Au, steel]
  metal_weights: [0.3, 0.2, 0.1, 0.1, 0.3]
  roughness_scale: 1.25          # GGX alpha = (twin roughness * scale)^2: 0.035-0.56, machined finishes
  diffuse_scale: 1.6             # Lambertian share under the lobe = twin albedo * scale: 0.016-0.16
  background_scale: 0.25         # plane albedo = twin background albedo * scale: 0.04-0.11, a dark fixture plate
  anisotropic_probability: 0.3   # brushed finishes
  anisotropy: [2.0, 6.0]         # alpha_u / alpha_v of a brushed finish
  seed_salt: 17
# Fixed test suites: `python -m src.generate renderer=pathtraced suite=NAME` writes each part as scan
# folders under root/<H>x<W>/ and keeps folders already written. Evaluation only: never train on them.
suites:
  validation:
    root: data/suites/pathtraced_validation
    split: test
    seed: 1000
    parts:
      - {size: [256, 256], n: 24}
      - {size: [480, 640], n: 8}
