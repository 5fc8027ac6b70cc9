# The main job's twin (`python -m src.train`, and `src.eval`'s test split): the default bench
# with the projected period drawn per scene over 0.8-2x the default's 40 projector px, so that
# the net learns fringes of about 7-18 camera px at the training size 128x128 (the checkpoint
# records what it measured as camera_period). A scan with longer fringes is shrunk to the trained
# range's longest period before restoring (docs/deploy.md, "Camera period"): the longer that
# period, the more camera pixels the net sees. Measured against one period: docs/evaluation.md.
# simulate=default: one period (about 9 camera px); simulate=wide: the widened twin.
defaults:
  - default                      # every key not named below keeps default.yaml's value
  - _self_
sequence:
  bits: 6                        # 2**6 x 40 x 0.8 = 2048 >= 1280: numbers the finest period
  period_scale: [0.8, 2.0]       # projected period = 40 x this (32-80 projector px), log-uniform per scene
