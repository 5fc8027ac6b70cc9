# The widened twin (`simulate=wide`): the default bench, with what varies
# between real rigs drawn per scene (src/simulate/variation.py). Every key is
# checked like default.yaml's: an unknown name or out-of-range value is an error
# naming the key. A knob given as [low, high] is drawn per scene (exposure,
# gain and period_scale log-uniform, the others uniform); a single value is fixed.
# Ranges here are sized for the training size 128x128; docs/simulate.md, "Wide twin".
defaults:
  - default                      # every key not named below keeps default.yaml's value
  - _self_
material:
  roughness: [0.1, 0.7]          # GGX perceptual roughness (alpha = r^2), range [0.02, 1]
  lobes: [ggx, blinn_phong, ward, brushed]   # highlight families, one drawn per scene
  lobe_weights: [2.0, 1.0, 1.0, 1.0]         # relative draw weights, one per lobe (>= 0, sum > 0)
  anisotropy: [0.3, 0.85]        # ward / brushed: alpha_x, alpha_y = alpha (1 +- a), range [0, 0.95]
camera:
  exposure: [0.5, 1.6]           # relative exposure time, > 0
  gain: [1.0, 1.5]               # > 0; scales signal and both noises
  gamma: [0.85, 1.35]            # residual projector gamma, > 0
  ambient: [0.0, 0.12]           # ambient light relative to the projector's white, range [0, 10]
  read_noise: [0.3, 2.0]         # grey levels, >= 0
  shot_noise: [0.01, 0.08]       # variance per grey level, >= 0
  defocus_px: [0.3, 2.5]         # projector defocus sigma, projector px, >= 0
  camera_blur_px: [0.0, 0.8]     # camera lens blur sigma, camera px, >= 0
  glare: [0.0, 0.08]             # share of the light spread into a veiling haze, range [0, 0.5]
  glare_radius: [0.05, 0.25]     # haze sigma, share of the image's longer side, range [0.005, 1]
  bloom: [0.0, 0.5]              # share of over-full charge spilled to neighbours, range [0, 1]
  bloom_px: [1.0, 3.0]           # spill sigma, camera px, range [0.3, 20]
  interreflection: [0.0, 0.03]   # strength of one specular bounce onto nearby surfaces, range [0, 1]
  interreflection_px: [2.0, 8.0] # blur of the bounce, camera px, range [0.5, 50]
  interreflection_shift: [0.02, 0.08]  # bounce offset, share of the image's longer side, range [0, 0.5]
sequence:
  bits: 6                        # 2**6 x 40 x 0.6 = 1536 >= 1280: numbers the finest period
  period_scale: [0.6, 11.0]      # projected period = 40 x this (24-440 projector px): ~6-100 camera px at 128x128
