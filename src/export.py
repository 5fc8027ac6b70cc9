"""``python -m src.export ckpt=PATH format=onnx|torchscript``: export the restoration net.

The exported model is the bare net: ``restored = f(fringe)`` with ``fringe``
``(B, C, tile, tile)`` float32 in [0, 1] (C = ``frames`` of the checkpoint: 1
= one frame per sample, N = a whole N-step stack), batch dynamic, spatial
size fixed to ``tile`` (the MA-FusionNet decoder pools its reflection map to
each skip's size: a shape-dependent adaptive pooling that the ONNX exporter
only accepts with constant sizes). Larger images are restored tile by tile
exactly as :mod:`src.models.tiling` does.

Two export-time substitutions, both numerically identical to the training
graph and checked after export (``check_tol``, default 1e-4, on random and
saturated inputs against the PyTorch net):

- deformable convolution: torchvision's ``deform_conv2d`` has no ONNX
  symbolic (torchvision 0.29 registers only nms / roi_align / roi_pool), so
  every ``DeformableConv2d`` is switched to its pure-torch ``grid_sample``
  form (``impl="grid"``, src/models/components/deform.py), which exports to
  ONNX ``GridSample`` (opset >= 16) and traces to plain TorchScript ops;
- reflection-map pooling: ``adaptive_avg_pool2d`` to an integer fraction of
  the size is replaced by ``avg_pool2d`` with kernel = stride = the factor.

The model file carries the checkpoint's metadata (sequence, steps, frames,
bit depth, tile, size multiple): ONNX ``metadata_props``, TorchScript extra
file ``restorer.json``. Outputs are never overwritten.
"""
from __future__ import annotations

import json
import logging
import os
from contextlib import contextmanager
from pathlib import Path

import hydra
import numpy as np
import torch
import torch.nn.functional as F
from omegaconf import DictConfig

from src.models.checkpoints import DIGEST_KEY, TORCHSCRIPT_META, load_onnx, load_torchscript, onnx_digest, weights_digest
from src.models.restorer import CheckpointError, FringeRestorer
from src.utils.cli import fail, run_hydra_cli
from src.utils.numbers import is_int, is_number
from src.utils.output_dirs import OutputPathError, check_output_path, temporary_file

log = logging.getLogger(__name__)

FORMATS = {"onnx": ".onnx", "torchscript": ".ts.pt"}


class ExportError(ValueError):
    """The export failed or the exported model does not match PyTorch."""


def _pool_reflection_exportable(reflection: torch.Tensor, size) -> torch.Tensor:
    """``adaptive_avg_pool2d`` for integer downsampling factors, as fixed-kernel ``avg_pool2d``."""
    h, w = int(reflection.shape[-2]), int(reflection.shape[-1])
    th, tw = int(size[0]), int(size[1])
    if (h, w) == (th, tw):
        return reflection
    if h % th or w % tw:  # not an integer factor: keep the exact op (export then needs it constant)
        return F.adaptive_avg_pool2d(reflection, (th, tw))
    return F.avg_pool2d(reflection, kernel_size=(h // th, w // tw), stride=(h // th, w // tw))


@contextmanager
def exportable(net: torch.nn.Module):
    """Switch ``net`` to its export-friendly, numerically identical ops for the block."""
    from src.models.components import mafusionnet

    impls = [(m, m.impl) for m in net.modules() if hasattr(m, "impl") and hasattr(m, "offset_mask")]
    pool = getattr(mafusionnet, "pool_reflection", None)
    try:
        for m, _ in impls:
            m.impl = "grid"
        if pool is not None:
            mafusionnet.pool_reflection = _pool_reflection_exportable
        yield net
    finally:
        for m, impl in impls:
            m.impl = impl
        if pool is not None:
            mafusionnet.pool_reflection = pool


class NetForExport(torch.nn.Module):
    """``forward(fringe (B, C, H, W)) -> (B, C, H, W)``; one positional input so
    both exporters see the same signature (phase-free: ``train_only``/``never``)."""

    def __init__(self, net: torch.nn.Module):
        super().__init__()
        self.net = net

    def forward(self, fringe: torch.Tensor) -> torch.Tensor:
        return self.net(fringe)


def check_inputs(channels: int, tile: int, seed: int = 0) -> list[torch.Tensor]:
    """Random test inputs `(B, C, tile, tile)`: uniform noise, and fringes with a
    clipped highlight (exercises the saturated branch of the output head)."""
    g = torch.Generator().manual_seed(seed)
    noise = torch.rand(2, channels, tile, tile, generator=g)
    yy, xx = torch.meshgrid(torch.arange(tile, dtype=torch.float32), torch.arange(tile, dtype=torch.float32),
                            indexing="ij")
    shifts = torch.arange(channels, dtype=torch.float32)[:, None, None] * 2 * np.pi / max(channels, 3)
    fringe = 0.5 + 0.45 * torch.cos(2 * np.pi * (xx + 0.3 * yy) / 21.0 + shifts)
    disc = ((yy - tile / 2) ** 2 + (xx - tile / 3) ** 2) < (tile / 6) ** 2
    fringe = torch.where(disc, (fringe * 3).clamp(max=1.0), fringe)[None]
    return [noise, fringe + 0.01 * torch.randn(fringe.shape, generator=g)]


def _metadata(restorer: FringeRestorer, fmt: str, tile: int) -> dict:
    return {"source_checkpoint": str(restorer.path), "format": fmt, "sequence": restorer.sequence,
            "steps": restorer.steps, "frames": restorer.frames, "bit_depth": restorer.bit_depth,
            "input": f"fringe (B, {restorer.frames}, {tile}, {tile}) float32 in [0, 1] of full scale",
            "output": f"restored (B, {restorer.frames}, {tile}, {tile}) float32 in [0, 1]",
            "tile": tile, "size_multiple": restorer.size_multiple, "phase_input": restorer.phase_input}


def _export_onnx(module: torch.nn.Module, example: torch.Tensor, path: Path, meta: dict, opset: int) -> None:
    import onnx

    torch.onnx.export(module, (example,), str(path), dynamo=False, opset_version=opset,
                      input_names=["fringe"], output_names=["restored"],
                      dynamic_axes={"fringe": {0: "batch"}, "restored": {0: "batch"}})
    model = onnx.load(str(path))
    for key, value in meta.items():
        model.metadata_props.add(key=key, value=str(value))
    model.metadata_props.add(key=DIGEST_KEY, value=onnx_digest(model))  # load_onnx verifies it
    onnx.save(model, str(path))


def _export_torchscript(module: torch.nn.Module, example: torch.Tensor, path: Path, meta: dict) -> None:
    # check_trace re-runs the trace and compares graphs, which differ by node names
    # only; the numeric check after export is the real test
    traced = torch.jit.trace(module, (example,), check_trace=False)
    meta = {**meta, DIGEST_KEY: weights_digest(traced.state_dict())}  # load_torchscript verifies it
    torch.jit.save(traced, str(path), _extra_files={TORCHSCRIPT_META: json.dumps(meta)})


def run_exported(path: Path, fmt: str, x: torch.Tensor) -> torch.Tensor:
    """Run an exported model file on `(B, C, H, W)` (onnxruntime on the CPU / torch.jit); its digest is
    verified first (``CheckpointError`` for a damaged or foreign file)."""
    if fmt == "onnx":
        import onnxruntime as ort

        model = load_onnx(path)
        session = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
        return torch.from_numpy(session.run(None, {"fringe": x.numpy()})[0])
    return load_torchscript(path)[0](x)


def export(ckpt: str | os.PathLike, fmt: str = "onnx", out: str | os.PathLike | None = None,
           tile: int | None = None, opset: int = 17, check_tol: float = 1e-4) -> dict:
    """Export the net of ``ckpt`` -> report dict (path, max abs error against PyTorch)."""
    check_options(fmt, tile, opset, check_tol)
    path = Path(out) if out else Path(ckpt).with_suffix(FORMATS[fmt])
    try:
        check_output_path(path, [ckpt], key="out", folder=False)
    except OutputPathError as err:
        raise ExportError(str(err)) from None
    if path.exists():
        raise FileExistsError(f"{path}: exists; exports are never overwritten (pass out=NEW_PATH)")
    restorer = FringeRestorer.from_checkpoint(ckpt, device="cpu", amp=False)
    if restorer.phase_input == "always":
        raise ExportError(f"{ckpt}: the net was trained with phase_input='always' and needs the decoded phase "
                          "as a second input; export supports fringe-only nets (train_only / never)")
    tile = int(tile or restorer.crop_size or restorer.tile)
    if tile % restorer.size_multiple:
        raise ExportError(f"tile={tile}: must be a multiple of the net's size multiple {restorer.size_multiple}")
    path.parent.mkdir(parents=True, exist_ok=True)
    net = restorer.net.eval()
    inputs = check_inputs(restorer.frames, tile)
    with torch.no_grad():
        reference = [net(x) for x in inputs]  # the PyTorch net as it restores (its own deform kernel)
    meta = _metadata(restorer, fmt, tile)
    tmp = str(temporary_file(path, "export"))  # a killed export's leftover is removed by the next one
    try:
        with torch.no_grad(), exportable(net):
            module = NetForExport(net).eval()
            if fmt == "onnx":
                _export_onnx(module, inputs[0][:1], Path(tmp), meta, opset)
            else:
                _export_torchscript(module, inputs[0][:1], Path(tmp), meta)
        with torch.no_grad():
            errors = [float((run_exported(Path(tmp), fmt, x) - ref).abs().max()) for x, ref in zip(inputs, reference)]
        if max(errors) > check_tol:
            raise ExportError(f"{path}: exported {fmt} model differs from PyTorch by {max(errors):.3g} "
                              f"(> check_tol={check_tol:g}); not written")
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    report = {**meta, "path": str(path), "max_abs_error": max(errors), "check_tol": check_tol}
    log.info("exported %s -> %s (max |exported - pytorch| = %.2e)", ckpt, path, max(errors))
    return report


def check_options(fmt, tile, opset, check_tol) -> None:
    """Every export option, before the checkpoint is read; ``ExportError`` names the key."""
    if fmt not in FORMATS:
        raise ExportError(f"format={fmt!r}: expected one of {sorted(FORMATS)}")
    if tile is not None and (not is_int(tile) or tile < 1):
        raise ExportError(f"tile={tile!r}: expected a positive number of pixels or null")
    if not is_int(opset) or opset < 16:
        raise ExportError(f"opset={opset!r}: expected an ONNX opset >= 16 (GridSample)")
    if not is_number(check_tol) or not 0 < check_tol < float("inf"):
        raise ExportError(f"check_tol={check_tol!r}: expected a tolerance > 0")


@hydra.main(version_base="1.3", config_path="../conf", config_name="export")
def main(cfg: DictConfig) -> None:
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    try:
        if cfg.get("ckpt") in (None, "???") or not isinstance(cfg.ckpt, str):
            raise ExportError(f"ckpt={cfg.get('ckpt')!r}: ckpt=PATH of a restoration checkpoint is required")
        if cfg.get("out") is not None and not isinstance(cfg.out, str):
            raise ExportError(f"out={cfg.out!r}: expected a file path or null")
        report = export(cfg.ckpt, cfg.format, cfg.get("out"), cfg.get("tile"), cfg.opset, cfg.check_tol)
    except (CheckpointError, ExportError, FileExistsError) as err:
        fail("export", err)
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    run_hydra_cli("export", "export", main)
