"""Benchmark: a 1624x1240 3-step scan reconstructed classically and with a checkpoint, on the CPU.

    python benchmarks/reconstruct.py ckpt=PATH scan=DIR [threads=2] [repeat=1] [full_res=true]

``scan``: a 1624x1240 scan folder with a ps3 sequence (``python -m src.generate scans=DIR n=1
split=test seed=7 size=[1240,1624]``). Times ``src.reconstruct``'s whole pipeline (read, restore,
decode, triangulate; no writing) per row, wall clock and this process's CPU time (on a machine
shared with other jobs the wall clock includes their share; CPU s / threads bounds it from
below), the min over ``repeat`` runs:

- classic 3-step decode (no checkpoint);
- restored in one pass; with the mirror self-ensemble (4 passes); with the order ensemble
  (2N = 6 passes); with both (24 passes: ``reconstruct``'s defaults when both are on);
- both ensembles and classic decoding again with ``refine=none``: what the default phase
  refinement (conf/refine/) costs;
- ONNX Runtime in one pass (the net exported by ``src.export``, run by the restorer's tiling);
- ``full_res``: one pass with the period resampling off (the net at the captured size), what a
  rig whose camera period already lies in the trained range costs.

The restorer resamples a scan to the camera period it was trained on (docs/deploy.md): the table
states the measured period and the size the net ran at. Ratio: seconds / classic decode's seconds
in the same run. Prints one Markdown table, with the command, machine and date once.
"""
from __future__ import annotations

import datetime
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import torch
import torch.nn.functional as F

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from src.models.period_scale import PeriodRange  # noqa: E402
from src.reconstruct import load_config, reconstruct  # noqa: E402


def _args(argv: list[str]) -> dict:
    args = {"ckpt": None, "scan": None, "threads": "2", "repeat": "1", "full_res": "true"}
    for arg in argv:
        key, _, value = arg.partition("=")
        if key not in args:
            raise SystemExit(f"reconstruct benchmark: unknown argument {arg!r} (known: {sorted(args)})")
        args[key] = value
    if args["ckpt"] is None or args["scan"] is None:
        raise SystemExit("reconstruct benchmark: need ckpt=PATH and scan=DIR")
    return args


def _timed(repeat: int, fn) -> tuple[tuple[float, float], object]:
    """(min wall seconds, min CPU seconds of this process) over ``repeat`` runs, and the last result."""
    best, cpu, result = float("inf"), float("inf"), None
    for _ in range(repeat):
        started, cpu_started = time.perf_counter(), time.process_time()
        result = fn()
        best, cpu = min(best, time.perf_counter() - started), min(cpu, time.process_time() - cpu_started)
    return (best, cpu), result


class _Patched:
    """Replace one attribute of ``FringeRestorer`` for the block (the ONNX and full-size rows)."""

    def __init__(self, name: str, value):
        from src.models.restorer import FringeRestorer

        self.cls, self.name, self.value = FringeRestorer, name, value

    def __enter__(self):
        self.old = getattr(self.cls, self.name)
        setattr(self.cls, self.name, self.value)

    def __exit__(self, *exc):
        setattr(self.cls, self.name, self.old)


def _onnx_forward(path: Path, tile: int):
    """A ``FringeRestorer._forward`` that runs the exported net (static ``tile x tile`` input) with
    ONNX Runtime; smaller inputs are padded to the tile (replicate) and cropped back."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = torch.get_num_threads()
    session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h, w = x.shape[-2:]
        padded = F.pad(x, (0, tile - w, 0, tile - h), mode="replicate") if (h, w) != (tile, tile) else x
        out = torch.cat([torch.from_numpy(session.run(None, {"fringe": t[None].numpy()})[0]) for t in padded])
        return out[..., :h, :w]

    return forward


def main(argv: list[str]) -> None:
    args = _args(argv)
    torch.set_num_threads(int(args["threads"]))
    repeat = int(args["repeat"])
    scan, ckpt = args["scan"], args["ckpt"]
    base = {"scan": scan, "out": "unused", "sequence": "ps3"}
    one = {"self_ensemble": False, "order_ensemble": False}
    # classic: the capture alone (reconstruct fuses a scan's exposures by default when there is no ckpt)
    rows = [("classic 3-step decode", {"fuse_exposures": False}), ("restore, one pass", {"ckpt": ckpt, **one}),
            ("restore, mirror self-ensemble (4 passes)", {"ckpt": ckpt, "self_ensemble": True, "order_ensemble": False}),
            ("restore, order ensemble (6 passes)", {"ckpt": ckpt, "self_ensemble": False, "order_ensemble": True}),
            ("restore, both ensembles (24 passes)", {"ckpt": ckpt, "self_ensemble": True, "order_ensemble": True}),
            ("restore, both ensembles, no phase refinement", {"ckpt": ckpt, "self_ensemble": True, "order_ensemble": True,
                                                              "refine": "none"}),
            ("classic 3-step decode, no phase refinement", {"fuse_exposures": False, "refine": "none"})]
    defaults = load_config(**base)
    results = []
    for label, options in rows:
        seconds, rec = _timed(repeat, lambda: reconstruct(load_config(**base, **options)))
        is_default = "ckpt" in options and all(k in defaults and defaults[k] == v for k, v in options.items() if k != "ckpt")
        results.append((label + (" = defaults" if is_default else ""), seconds, rec.summary))
        print(f"{label}: {seconds}", file=sys.stderr, flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        from src.export import export

        tile = 256
        onnx = Path(tmp) / "net.onnx"
        export(ckpt, "onnx", out=onnx, tile=tile)
        with _Patched("_forward", _onnx_forward(onnx, tile)):
            seconds, rec = _timed(repeat, lambda: reconstruct(load_config(**base, ckpt=ckpt, **one)))
        results.append(("ONNX Runtime, one pass", seconds, rec.summary))
    if args["full_res"] == "true":
        whole = PeriodRange(1.0, 1e6, 1.0, 0)
        with _Patched("camera_period", property(lambda self: whole, lambda self, v: None)):
            seconds, rec = _timed(repeat, lambda: reconstruct(load_config(**base, ckpt=ckpt, **one)))
        results.append(("restore, one pass, at the captured size (no resampling)", seconds, rec.summary))

    h, w = results[0][2]["image_size"]
    mp = h * w / 1e6
    classic = results[0][1][0]
    print(f"command: python benchmarks/reconstruct.py {' '.join(argv)}")
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, torch threads "
          f"{torch.get_num_threads()}; date: {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC; "
          f"scan {w}x{h} ({mp:.2f} MP)")
    print("| pipeline | measured period px | net ran at | s | CPU s | ms / MP | x classic |")
    print("|---|---|---|---|---|---|---|")
    for label, (seconds, cpu), summary in results:
        period = summary.get("camera_period") or {}
        size = period.get("restored_size")
        ran = "-" if not period else (f"{size[1]}x{size[0]}" if period.get("zoom") != 1.0 else f"{w}x{h}")
        measured = f"{period['measured_px']:.1f}" if period else "-"
        print(f"| {label} | {measured} | {ran} | {seconds:.2f} | {cpu:.2f} | {1000 * seconds / mp:.0f} | "
              f"{seconds / classic:.1f} |")


if __name__ == "__main__":
    main(sys.argv[1:])
