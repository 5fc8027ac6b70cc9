# Shared settings of every restoration model config (RestorationModule): batch keys, decoding, optimiser.
# Not a model by itself (it has no net): select mafusionnet_* / unet / dcmcnet / gan.
defaults:
  - /loss@loss: fringe
  - /decode@decode: training  # conf/decode/: the metrics' and the phase input's decode (model.decode.*=... to change)
  - _self_

_target_: src.models.restoration_module.RestorationModule
_recursive_: false            # net / loss / optimizer reach the module as configs (plain dicts in the checkpoint)
sequence: ps3                 # restored phase-shift sequence: batch keys shiny/ps3 -> diffuse/ps3
frames: 1                     # 1: one frame per forward (the paper) | N: the whole N-step stack at once
phase_input: train_only       # train_only (paper: E_phi in training, modality dropout) | always | never
phase_source: capture         # phase fed to E_phi: decoded from the capture | truth
bit_depth: 8
crop_size: ${oc.select:data.crop_size,256}
period: null                  # projector px per fringe period; null = from the datamodule's scenes
input_prefix: shiny
target_prefix: diffuse
gray_source: null             # Gray code used to unwrap restored fringes; null = input_prefix
reference_sequence: ps12      # matte 12-step reference for aae_ref12
target: matte                 # matte: the matte twin's frames (paper) | normalised: their ideal fringes (output: fringe)
coverage_tolerance: 0.1       # rad: accurate coverage counts points this close to the reference
evaluate_capture: true        # also log val/capture/*: the unrestored capture (the "3-step" baseline)
optimizer:
  _target_: torch.optim.Adam  # paper 4.2: Adam, lr 1e-4, step decay
  _partial_: true
  lr: 1.0e-4
  fused: true                 # one fused kernel updates all parameters (same update, faster); drop it for optimizers without `fused`
scheduler:
  _target_: torch.optim.lr_scheduler.StepLR
  _partial_: true
  step_size: 30
  gamma: 0.5
