# MA-FusionNet, `tiny` preset: same structure as `paper`, widths cut so it trains on 2 CPU cores.
# It restores ideal fringes (output: fringe, target: normalised; src/models/components/fringe_space.py):
# the capacity of a short CPU fit goes to the phase, none to re-painting the matte albedo.
defaults:
  - mafusionnet_paper
  - _self_

crop_size: ${oc.select:data.crop_size,128}
target: normalised
frames: N                       # the fringe head restores whole N-step stacks
optimizer:
  lr: 4.0e-3                    # decayed over the time budget by callbacks.budget_lr (cosine)
scheduler: null
order_augment: true             # train on each sample's stacks in a random one of their 6 3-step orderings (1000-step A/B,
                                # 24-pass test: seed 42 85.1 -> 86.3 %, seed 1 85.3 -> 85.4 % accurate coverage; AAE alike)
channels_last: true             # oneDNN's layout: ~12 % faster CPU steps, same numbers
phase_input: never              # E_phi (paper: training only) costs 15 % of a CPU step; the fringe head
                                # already starts from the capture's phase
net:
  stem_width: 16                # the phase is fixed at full resolution: the full-res path needs the width
  phase_width: 4
  widths: [12, 16, 24, 32, 48]
  depths: [1, 1, 1, 1]
  heads: [1, 1, 2, 2]
  mlp_ratio: 2.0
  decoder_depth: 2              # 3-min main-job fits: 2 -> 79.4 % accurate coverage, 1 -> 77.6 %
  output: fringe
  confidence_floor: 0.3         # eval: restored pixels below 30 % of the ideal amplitude make no point
  kernel_size: 7                # the capture's phase filtered by a predicted 7x7 kernel per pixel before the correction
                                # (not in the paper; blocks.RestorationOutput). 1000-step A/B: 0 -> 78.2 %, 5 -> 82.4 %,
                                # 7 -> 83.8 %, 9 -> 82.7 %, 11 -> 82.7 % accurate coverage; +7 % step time
  kernel_compensation: true     # the kernel's neighbours rotated by the local phase ramp first, so it may average across
                                # the fringes too (fringe_space.compensate_phase_ramp). 1000-step A/B (order_augment on,
                                # 24-pass test): seed 42 86.3 -> 87.7 %, 0.0414 -> 0.0380 rad; seed 1 85.4 -> 88.0 %, 0.0449 -> 0.0394
