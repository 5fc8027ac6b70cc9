# The scan format's plain N-step rule: B >= 1.5 grey levels, a pixel with any clipped frame makes
# no point, plain Gray code. More steps mean more chances of a clipped frame, so on shiny parts
# 12-step can make fewer right points than 3-step (docs/structured_light.md, "Decode options").
defaults:
  - paper
  - _self_

saturated: drop            # drop | keep | fit, see paper.yaml
min_gray_contrast: 0.0     # off
order_repair: false
