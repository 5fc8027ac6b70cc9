# Local-fit phase refinement (src.structured_light.phase_refine): the dim, unclipped pixels whose
# phase is the capture's own measurement take the value of a robust weighted quadratic fit over
# their (2 radius + 1)^2 neighbours, where the fit is sure of it; every other pixel keeps its
# phase bit for bit. refine=none: off. Reasons and measurements: docs/structured_light.md.
_target_: src.structured_light.phase_refine.PhaseRefineOptions
enabled: true
radius: 4              # window half-size, pixels (9x9)
min_noise: 0.03        # rad: pixels with less modelled phase noise keep their phase
max_std: 0.0356        # rad: the fit's own std must be below this (0.1 rad / 2.81: within 0.1 rad with 99.5 % probability) ...
max_std_ratio: 0.5     # ... and below this share of the pixel's noise
max_step: 3.0          # the largest change, in the pixel's noise sigmas
residual_cut: 3.0      # neighbours off by more sigmas than this are left out of the fit
iterations: 2          # reweighting passes after the first fit
min_inliers: 0.9       # share of the usable neighbours the fit must keep
max_chi2_ratio: 1.5    # window reduced chi-square at most this times the scan's median
max_correlation: null  # e.g. 0.2: lag-1 correlation of the fit's residuals at most this (white camera noise:
                       # about 0 +- 0.08); null: no such test (docs/structured_light.md: what it trades)
check_radius: null     # e.g. 3: the cross-scale test: a (2 check_radius + 1)^2 window's fit must agree with the
                       # full window's (and each binned level with the level below) ...; null: no such test
check_sigmas: 2.0      # ... to within this many sigmas of their difference (docs/structured_light.md: what it trades)
min_fill: 0.6          # share of the window that is usable (eligible neighbours)
max_centroid: 0.35     # weighted centroid of the usable neighbours within this share of the radius
levels: 2              # where the full-resolution fit is not sure: also fit the phase binned 2x2 (a window twice as wide)
agree_gap: 0.05        # rad, with a model: where no fit is sure, the mean of the fit and the model's phase where they differ
                       # by less than this (half the 0.1 rad tolerance) ...; null: never
agree_max_std: 0.05    # ... the fit's std is below this (rad) and it passes every test but max_std(_ratio) and max_centroid
agree_precise: true    # with a model: the precise pixels (noise <= min_noise, never fitted) take the mean of their phase
                       # and the model's where the two differ by less than agree_gap
weight_floor: 0.15     # rad, added in quadrature to each neighbour's calibrated noise in the fit's weights, so a few bright
                       # neighbours (beside highlights, where glare and blooming bias the phase) do not settle a dim
                       # pixel's fit alone; the fit's std stays its own under the noise (0: weights 1 / sigma^2)
harmonic: true         # estimate the N-step decode's harmonic phase error a sin(N phi) + b cos(N phi) (residual projector gamma)
                       # from the fits' residuals and take it out of the phase the fits read; unrefined pixels keep theirs
camera:                # noise model sigma_I^2 = read_noise^2 + shot_noise * A, grey levels (its scale is calibrated per scan)
  read_noise: 1.0
  shot_noise: 0.03
  full_scale: 255.0
chunk: 16384           # centre pixels fitted at once (about 3 KB each; a chunk of about 50 MB runs faster than larger ones)
