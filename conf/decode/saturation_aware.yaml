# The classic default of src.reconstruct: each pixel's phase from its unclipped frames (least
# squares), a point when >= 3 of them remain and B >= 1.5; plain Gray code. More steps leave more
# frames to fit instead of more chances to drop a pixel (docs/structured_light.md, "Decode options").
defaults:
  - strict
  - _self_

saturated: fit             # drop | keep | fit, see paper.yaml
