# python -m src.export ckpt=PATH format=onnx|torchscript [key=value ...]
# Exports the restoration net of a checkpoint (docs/deploy.md): input
# fringe (B, C, tile, tile) in [0, 1], output restored (B, C, tile, tile).
# The exported model is run on random and fringe inputs and compared with
# PyTorch before it is written.

ckpt: ???                # restoration checkpoint (.ckpt, model_kind restoration or gan)
format: onnx             # onnx (onnxruntime) | torchscript (torch.jit.load)
out: null                # output file; null: next to the checkpoint, <ckpt stem>.onnx / .ts.pt (never overwritten)
tile: null               # spatial size of the exported graph; null: the checkpoint's crop_size (else 256)
opset: 17                # ONNX opset (GridSample needs >= 16)
check_tol: 1.0e-4        # max |exported - pytorch| accepted on the check inputs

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
