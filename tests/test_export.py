"""Export of the restoration net: ONNX (onnxruntime, CPU) and TorchScript match PyTorch within 1e-4."""
import json

import onnx
import pytest
import torch

from src.export import ExportError, export, run_exported
from src.models.restorer import CheckpointError, FringeRestorer
from src.models.tiling import tiled_apply
from tests.test_restorer import fringes, make_checkpoint

TOL = 1e-4


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


@pytest.mark.parametrize("fmt,use_dc", [("onnx", True), ("onnx", False), ("torchscript", True)],
                         ids=["onnx-dc", "onnx-no_dc", "torchscript-dc"])
def test_export_matches_pytorch(tmp_path, fmt, use_dc):
    """Random-initialised nets (non-zero output head and deformable offsets, so
    the deformable sampling really moves); fresh random inputs after export."""
    ckpt = make_checkpoint(tmp_path / "m.ckpt", randomize=True, use_dc=use_dc, seed=3)
    report = export(ckpt, fmt, tile=64)
    path = tmp_path / ("m.onnx" if fmt == "onnx" else "m.ts.pt")
    assert report["path"] == str(path) and path.is_file() and report["max_abs_error"] <= TOL
    net = FringeRestorer.from_checkpoint(ckpt, device="cpu").net
    for seed, batch in ((10, 1), (11, 3)):  # dynamic batch
        x = torch.rand(batch, 1, 64, 64, generator=torch.Generator().manual_seed(seed))
        x[..., 20:40, 10:30] = 1.0  # a clipped highlight
        with torch.no_grad():
            ref = net(x)
            got = run_exported(path, fmt, x)
        assert got.shape == ref.shape
        assert (got - ref).abs().max() <= TOL
    if fmt == "onnx":
        meta = {p.key: p.value for p in onnx.load(str(path)).metadata_props}
    else:
        extra = {"restorer.json": ""}
        torch.jit.load(str(path), _extra_files=extra)
        meta = json.loads(extra["restorer.json"])
    assert meta["sequence"] == "ps4" and str(meta["tile"]) == "64" and str(meta["frames"]) == "1"


@pytest.mark.parametrize("fmt", ["onnx", "torchscript"])
def test_export_of_the_kernel_filtered_fringe_head(tmp_path, fmt):
    """The main job's head (``output: fringe``, ``kernel_size``: per-pixel kernels over shifted slices,
    ``kernel_compensation``: neighbours rotated by the local phase ramp, without trigonometry)."""
    ckpt = make_checkpoint(tmp_path / "k.ckpt", sequence="ps3", frames="N", randomize=True, seed=5,
                           output="fringe", kernel_size=5, kernel_compensation=True, confidence_floor=0.3)
    report = export(ckpt, fmt, tile=64)
    assert report["max_abs_error"] <= TOL
    net = FringeRestorer.from_checkpoint(ckpt, device="cpu").net
    x = torch.rand(2, 3, 64, 64, generator=torch.Generator().manual_seed(12)) * 0.6 + 0.2
    x[..., 20:40, 10:30] = 1.0
    with torch.no_grad():
        ref = net(x)
        got = run_exported(tmp_path / ("k.onnx" if fmt == "onnx" else "k.ts.pt"), fmt, x)
    assert (got - ref).abs().max() <= TOL


def test_exported_onnx_restores_full_frames_by_tiles(tmp_path):
    """Deployment path without PyTorch nets: the ONNX model under the same tiling
    reproduces FringeRestorer.restore on an image larger than the tile."""
    import onnxruntime as ort

    ckpt = make_checkpoint(tmp_path / "n.ckpt", sequence="ps3", frames="N", randomize=True, seed=4)
    export(ckpt, "onnx", tile=64)
    session = ort.InferenceSession(str(tmp_path / "n.onnx"), providers=["CPUExecutionProvider"])
    # keep_reliable off: the net under the tiling is compared, not the captured pixels restore() puts back
    restorer = FringeRestorer.from_checkpoint(ckpt, device="cpu", tile=64, overlap=16, keep_reliable=None)
    frames = fringes(3, 100, 150, saturate=1.8)
    expected, _ = restorer.restore(frames)
    got = tiled_apply(lambda t: torch.from_numpy(session.run(None, {"fringe": t.numpy()})[0]),
                      frames[None], tile=64, overlap=16, multiple=32)[0].clamp(0, 1)
    assert (got - expected).abs().max() <= TOL


def test_export_errors(tmp_path):
    ckpt = make_checkpoint(tmp_path / "e.ckpt")
    with pytest.raises(ExportError, match="format='tflite'"):
        export(ckpt, "tflite")
    with pytest.raises(ExportError, match="multiple of the net's size multiple 32"):
        export(ckpt, "onnx", tile=48)
    with pytest.raises(CheckpointError, match="model_kind is 'segmenter'"):
        export(make_checkpoint(tmp_path / "s.ckpt", kind="segmenter"), "onnx")
    export(ckpt, "torchscript", tile=32)
    with pytest.raises(FileExistsError, match="never overwritten"):
        export(ckpt, "torchscript", tile=32)
