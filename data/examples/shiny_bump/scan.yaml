format: 1
projector: {width: 1280, height: 720, axis: x}
phase_shift:
  ps4:
    steps: 4
    period: 40
    offset: 0.0
    files: [ps4_00.png, ps4_01.png, ps4_02.png, ps4_03.png]
  ps3:
    steps: 3
    period: 40
    offset: 0.0
    files: [ps3_00.png, ps3_01.png, ps3_02.png]
gray_code:
  bits: 5
  files: [gc_00.png, gc_01.png, gc_02.png, gc_03.png, gc_04.png]
  inverse_files: [gci_00.png, gci_01.png, gci_02.png, gci_03.png, gci_04.png]
  complementary: gc_comp.png
white: white.png
black: black.png
calibration: calibration.yaml
truth: {phase: truth_phase.npy, depth: truth_depth.npy, mask: truth_mask.png}
