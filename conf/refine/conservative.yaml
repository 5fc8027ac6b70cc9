# Phase refinement that puts keeping classic's right pixels first, for glare-heavy rigs: local_fit
# with the cross-scale test on (check_radius), no agreement with the network's phase (agree_gap),
# the plain 1 / sigma^2 weights (weight_floor) and a fit sure to 4 sigmas (max_std), so fewer fits
# that glare, blooming or interreflection bias are taken, at some accurate coverage.
# What it trades, measured on every test suite: docs/structured_light.md, "Phase refinement".
defaults:
  - local_fit
  - _self_
check_radius: 3
agree_gap: null
agree_precise: false   # needs agree_gap: off with it, so that the summary records what ran
weight_floor: 0.0      # with the floor, the cross-scale test lets more biased fits through
max_std: 0.025         # rad: 0.1 rad / 4, against local_fit's 0.1 / 2.81: room for a bias that the noise model lacks
