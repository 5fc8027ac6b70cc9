# Paper loss with the saturated / non-phase pixels counted 5x (they are a few % of the pixels).
defaults:
  - fringe
  - _self_
npr_weight: 4.0
