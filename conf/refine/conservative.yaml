# Phase refinement that puts keeping classic's right pixels first, for glare-heavy rigs: local_fit
# with the cross-scale test on (check_radius) and no agreement with the network's phase (agree_gap),
# so fewer fits that glare, blooming or interreflection bias are taken, at some accurate coverage.
# What it trades, measured on every test suite: docs/structured_light.md, "Phase refinement".
defaults:
  - local_fit
  - _self_
check_radius: 3
agree_gap: null
agree_precise: false   # needs agree_gap: off with it, so that the summary records what ran
