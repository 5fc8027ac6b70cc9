# MA-FusionNet, `tiny` preset: the structure of `paper` with narrow widths, sized to train on 2 CPU cores.
# It restores ideal fringes (output: fringe, target: normalised; docs/models.md, docs/training.md).
defaults:
  - mafusionnet_paper
  - _self_

crop_size: ${oc.select:data.crop_size,128}
target: normalised
frames: N                       # the fringe head restores whole N-step stacks
optimizer:
  lr: 4.0e-3                    # decayed over the time budget by callbacks.budget_lr (cosine)
scheduler: null
order_augment: true             # true: train on each sample's stacks in a random one of their 2N orderings that are
                                # N-step stacks again (6 for 3-step); false: captured order only
channels_last: true             # true: CPU training steps in the channels-last memory layout (same numbers, faster)
phase_input: never              # never | train_only (paper) | always: when the phase encoder E_phi gets the phase
net:
  stem_width: 16                # channels of the full-resolution stem
  phase_width: 4
  widths: [12, 16, 24, 32, 48]
  depths: [1, 1, 1, 1]
  heads: [1, 1, 2, 2]
  mlp_ratio: 2.0
  decoder_depth: 2              # conv blocks per decoder stage (>= 1)
  output: fringe
  confidence_floor: 0.3         # [0, 1), eval only: restored pixels below this share of the ideal amplitude make no point
  kernel_size: 7                # 0 (off) or odd K >= 3: the capture's phase averaged by a K x K kernel the net predicts
                                # per pixel, before the correction (output: fringe only; not in the paper)
  kernel_compensation: true     # with kernel_size > 0: rotate the kernel's neighbours by the local phase ramp first, so it
                                # can average across the fringes as well as along them (fringe_space.compensate_phase_ramp)
