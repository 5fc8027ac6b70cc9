# The restoration models' decode (conf/model/restoration_base.yaml): validation metrics, the
# phase input E_phi and the ideal-fringe target. As decode=paper, but a pixel with a clipped
# frame makes no point.
defaults:
  - paper
  - _self_

saturated: drop            # drop | keep | fit, see paper.yaml
