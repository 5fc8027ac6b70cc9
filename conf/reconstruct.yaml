# python -m src.reconstruct scan=DIR out=DIR [sequence=ps4] [key=value ...]
# Decodes one scan folder (docs/scan_format.md) into phase, validity,
# depth and a point cloud. Documentation: docs/reconstruct.md.

scan: ???                # scan folder (with scan.yaml)
out: ???                 # output folder: created; a non-empty one is refused unless overwrite=true; never the scan folder, inside it or around it
sequence: null           # phase-shift sequence to decode; null: the model's sequence with ckpt, else ps4 if present, else the first listed
                         # decode rules: the conf/decode/ group (decode=strict, decode.min_modulation=3, ...);
                         # phase refinement: the conf/refine/ group (refine=none, refine=conservative, refine.max_std=0.05, ...)
ckpt_gray_rule: true     # with ckpt: decode.min_gray_contrast / order_repair as the checkpoint was trained with
                         # (main job: 2 grey levels, repair); false: as decode says
fuse_exposures: null     # per-pixel multi-exposure fusion (ME baseline); null: on when the scan has exposures and no ckpt
reference_min_modulation: 10.0  # scans without truth: ps12 pixels with B >= this (grey levels) are the coverage reference
depth: auto              # auto: depth.npy + points.ply when the scan has a calibration; true: require one (an error
                         # before anything is decoded when it has none); false: phase only, even when calibrated
ckpt: null               # restoration checkpoint: restore the sequence's frames before decoding
confidence_floor: null   # fringe-head nets: restored pixels below this share of the ideal amplitude make no point
                         # (higher: fewer, surer points); null: the checkpoint's own (main job: 0.3)
self_ensemble: true      # ckpt: restore each tile as the mean over its 4 mirror images, as the main job's test and
                         # src.eval do (4x the inference time; false: one pass; docs/deploy.md)
order_ensemble: true     # ckpt: ... and over the 2N orderings of the N-step stack that are N-step stacks again (2N x more;
                         # nets that restore the stack as channels only), as the main job's test and src.eval do
keep_reliable: 1.5       # ckpt: unclipped pixels with modulation >= this (grey levels) keep their captured frames, so
                         # their classic phase (do no harm); null: every pixel takes the model's output (docs/deploy.md)
harm_bound: null         # ckpt, with keep_reliable: null keeps those pixels' captured frames; {read_noise: 1.0, shot_noise: 0.03,
                         # k: 2} moves their phase towards the model's by at most k sigma of the capture's own phase
                         # noise (grey levels; src.models.do_no_harm, docs/deploy.md)
clipped_share: 0.5       # ckpt, scan shrunk to the trained camera period: a sample whose footprint is clipped over more
                         # than this share is full scale, as clipping looked in training; null: the plain anti-aliased shrink
shrink_period: null      # ckpt, scan of longer fringes than the net was trained on: the camera period (px, inside the
                         # checkpoint's camera_period range) to shrink it to; shorter: fewer pixels to restore, faster,
                         # less detail (docs/deploy.md); null: the range's longest
device: null             # torch device for ckpt inference; null: the restorer's choice
overwrite: false         # replace a previous reconstruct output in out, nothing else (the old result stays until the new one is complete)
progress: auto           # rich progress on stderr: auto (when stderr is a terminal), true, false

defaults:
  - _self_
  - decode: saturation_aware   # clipped frames left out of each pixel's fit; decode=strict drops such pixels
  - refine: local_fit          # dim unclipped pixels of the capture's own phase: a local quadratic fit where it is sure
                               # (conf/refine/, src.structured_light.phase_refine); refine=none: off;
                               # refine=conservative: fewer fits, for glare-heavy rigs (docs/structured_light.md)
  - override hydra/hydra_logging: none
  - override hydra/job_logging: none

hydra:
  output_subdir: null    # no .hydra/ folder
  run:
    dir: .               # no outputs/<date>/ folder; the working directory is unchanged
  job:
    chdir: false
