# Mask-guided adaptive fringe fusion (paper 3.1), applied on the fly to training samples.
name: mgaf
transform:
  _target_: src.data.mgaf.MGAF
  p: 0.2                          # [0, 1]: probability that a training sample is fused
  frames_key: shiny/${data.sequence}
  mask_source: truth              # truth | threshold | segmenter
  mask_threshold: 0.05            # mean intensity above this = foreground (mask_source=threshold)
  mask_checkpoint: null           # segmenter .ckpt (mask_source=segmenter), e.g. from +experiment=segmenter
  thresholds:                     # what counts as a non-phase region (NPR)
    saturation: 0.996             # any frame >= 254/255
    min_modulation: 1.5           # B in 8-bit grey levels (paper: 1.5)
    underexposure: 0.03           # brightest frame below ~8/255
    full_scale: 255.0
    dilate: 0                     # grow R_t by this many pixels (1 merges the clipped crests of bright parts)
  margin: 0.1                     # reference crop 10 % larger than R_t (step 2)
  jitter: false                   # let the centre crop slide inside the margin (step 3)
  top_k: 4                        # draw the donor among the 4 best-overlapping other scenes
  min_overlap: 0.5                # a same-scene donor must cover half of R_t to be preferred
  min_area: 16                    # smaller R_t: leave the sample alone
figure_samples: 4                 # MGAF examples in the run's artifacts (target, reference, mask, fused)
