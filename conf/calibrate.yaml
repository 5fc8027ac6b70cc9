# python -m src.calibrate capture=DIR out=DIR [key=value ...]
# Camera-projector calibration from a calibration capture folder (one x/ and
# y/ scan folder per board pose, see docs/deploy.md). Writes out/calibration.yaml
# (docs/scan_format.md conventions: X_p = R X_c + T, mm) and out/calibration_report.json.

capture: ???             # calibration capture folder (with calibration_capture.yaml)
out: ???                 # output folder: created; a non-empty one is refused unless overwrite=true
sequence: null           # phase-shift sequence to decode; null: the one with the most steps
window: 10               # half-size (camera px) of the local-homography window around each feature
min_modulation: 5.0      # decoded pixels used for projector features need B >= this (grey levels of full scale)
fix_k3: true             # do not estimate k3 (unstable with a handful of poses)
zero_tangent: false      # force p1 = p2 = 0
refine_intrinsics: true  # stereoCalibrate refines both intrinsics jointly with R, T
overwrite: false         # replace a non-empty out (the old result stays until the new one is complete)

defaults:
  - _self_
  - override hydra/hydra_logging: none
  - override hydra/job_logging: none

hydra:
  output_subdir: null
  run:
    dir: .
  job:
    chdir: false
