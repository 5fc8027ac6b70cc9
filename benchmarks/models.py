"""Benchmark: cost of every restoration model and ablation variant (params, GFLOPs, CPU latency, peak memory).

    python benchmarks/models.py [--threads 2] [--sizes 256 512] [--models mafusionnet_paper dcmcnet ...]
                                [--rounds 4] [--out outputs/benchmarks/models.json]

Each net is built from its ``conf/model/<name>.yaml`` (``net`` node, one
frame per call, ``channels: 1``); params, FLOPs and memory are measured in a
fresh subprocess per model, so ``ru_maxrss`` is that model's own peak. Per
model and size, batch 1, eval mode, no grad:

- ``params``: trainable parameters (M);
- ``GFLOPs``: ``torch.utils.flop_counter.FlopCounterMode`` total (1 multiply-add
  = 2 FLOPs) of one forward; the deformable conv runs as ``grid_sample`` +
  ``matmul`` on the CPU, whose matmul is counted (the bilinear sampling is not);
- ``latency``: best-of wall-clock of one forward over ``--rounds`` rounds
  that run every model once in turn, after a warm-up (the median is in the
  JSON, ``--out``). Best-of and round-robin because the CPU is shared: every
  model sees the same neighbours, so the ratios hold when absolute times
  drift. GPU: median over ``--budget`` seconds;
- ``peak MB``: growth of the process's peak RSS over the model's forwards at
  that size and below (includes allocator caching; CPU only).

With a GPU the table adds CUDA latency (fp32 and fp16 autocast) and peak
``max_memory_allocated`` at the camera's 1624x1240 (padded to 1632x1248 inside
the nets). It also times the tiny preset's forward+backward at batch 8 x 3 x
128 x 128 (the main job's CPU training step), when ``mafusionnet_tiny`` is listed. Ratios are against
``dcmcnet`` (the paper goal: ``mafusionnet_paper`` <= 2x) and
``mafusionnet_paper`` (``mafusionnet_lite`` <= 0.5x latency).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

DEFAULT_MODELS = [
    "mafusionnet_paper",
    "mafusionnet_no_dc",
    "mafusionnet_no_rama",
    "mafusionnet_no_dc_rama",
    "mafusionnet_lite",
    "mafusionnet_tiny",
    "dcmcnet",
    "unet",
    "gan",
    "segmenter",
]
GPU_SIZE = (1240, 1624)  # (H, W) of the paper's camera


def build_net(name: str):
    """The net of ``conf/model/<name>.yaml`` with one input frame (segmenter, and the ``fringe`` head of the
    tiny preset, which restores whole stacks: the 3 frames they see)."""
    import hydra
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose(overrides=[f"+model={name}"])
    channels = 3 if name == "segmenter" or cfg.model.net.get("output") == "fringe" else 1
    return hydra.utils.instantiate(cfg.model.net, channels=channels, _convert_="all").eval(), channels


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


def time_forward(fn, budget: float, min_runs: int = 3, max_runs: int = 10) -> tuple[float, float]:
    """``(best, median)`` seconds of ``fn()`` after a warm-up; best-of is what a shared machine can be trusted for."""
    fn()  # warm-up: oneDNN primitive creation, allocator growth
    times: list[float] = []
    start = time.perf_counter()
    while len(times) < min_runs or (time.perf_counter() - start < budget and len(times) < max_runs):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times), statistics.median(times)


def measure(name: str, sizes: list[int], budget: float, threads: int) -> dict:
    """Run inside the child process: params, FLOPs and peak memory of one model at every size (+ GPU timing)."""
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    torch.set_num_threads(threads)
    torch.manual_seed(0)
    net, channels = build_net(name)
    row: dict = {"model": name, "net": type(net).__name__, "params_m": sum(p.numel() for p in net.parameters()) / 1e6}
    base = peak_rss_mb()
    for size in sizes:
        x = torch.rand(1, channels, size, size)
        with torch.no_grad():
            with FlopCounterMode(display=False) as counter:
                net(x)
            row[f"gflops_{size}"] = counter.get_total_flops() / 1e9
            net(x)
        row[f"peak_mb_{size}"] = peak_rss_mb() - base
    if torch.cuda.is_available():
        gpu = net.cuda().eval()
        x = torch.rand(1, channels, *GPU_SIZE, device="cuda")

        def run(amp: bool):
            def fn():
                with torch.no_grad(), torch.autocast("cuda", dtype=torch.float16, enabled=amp):
                    gpu(x)
                torch.cuda.synchronize()
            return fn

        for amp in (False, True):
            torch.cuda.reset_peak_memory_stats()
            row[f"gpu_ms_{'fp16' if amp else 'fp32'}"] = 1e3 * time_forward(run(amp), budget)[1]
            row[f"gpu_peak_mb_{'fp16' if amp else 'fp32'}"] = torch.cuda.max_memory_allocated() / 2**20
        row["gpu"] = torch.cuda.get_device_name()
    return row


def interleaved_latency(names: list[str], sizes: list[int], rounds: int, threads: int) -> dict[str, dict[str, float]]:
    """CPU latency of every model, one forward per model per round, best and median over rounds.

    Round-robin in one process: on a shared machine every model sees the same
    neighbours, so the ratios between models hold even when the absolute times drift.
    """
    import torch

    torch.set_num_threads(threads)
    nets = {name: build_net(name) for name in names}
    out: dict[str, dict[str, float]] = {name: {} for name in names}
    with torch.no_grad():
        for size in sizes:
            inputs = {name: torch.rand(1, channels, size, size) for name, (_, channels) in nets.items()}
            times: dict[str, list[float]] = {name: [] for name in names}
            for name, (net, _) in nets.items():
                net(inputs[name])  # warm-up
            for _ in range(rounds):
                for name, (net, _) in nets.items():
                    t0 = time.perf_counter()
                    net(inputs[name])
                    times[name].append(time.perf_counter() - t0)
            for name in names:
                out[name][f"cpu_ms_{size}"] = 1e3 * min(times[name])
                out[name][f"cpu_median_ms_{size}"] = 1e3 * statistics.median(times[name])
    if "mafusionnet_tiny" in nets:
        train, tiny_channels = nets["mafusionnet_tiny"]
        train = train.train()
        x = torch.rand(8, tiny_channels, 128, 128)

        def step():
            train.zero_grad(set_to_none=True)
            train(x).square().mean().backward()

        best, median = time_forward(step, 2.0, min_runs=5)
        out["mafusionnet_tiny"]["train_tiny_ms"], out["mafusionnet_tiny"]["train_tiny_median_ms"] = 1e3 * best, 1e3 * median
    return out


def fmt(value, digits: int = 1) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def table(rows: list[dict], sizes: list[int]) -> str:
    by_name = {r["model"]: r for r in rows}
    big = max(sizes)
    ref_dc = by_name.get("dcmcnet", {}).get(f"cpu_ms_{big}")
    ref_paper = by_name.get("mafusionnet_paper", {}).get(f"cpu_ms_{big}")
    gpu = any("gpu_ms_fp32" in r for r in rows)
    head = ["model", "net", "params M"]
    for size in sizes:
        head += [f"GFLOPs {size}", f"CPU ms {size}", f"peak MB {size}"]
    head += [f"x dcmcnet ({big})", f"x paper ({big})"]
    if gpu:
        head += ["GPU ms fp32 1624x1240", "GPU ms fp16", "GPU peak MB fp32"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r["model"], r["net"], fmt(r["params_m"], 2)]
        for size in sizes:
            cells += [fmt(r.get(f"gflops_{size}"), 2), fmt(r.get(f"cpu_ms_{size}")), fmt(r.get(f"peak_mb_{size}"), 0)]
        ms = r.get(f"cpu_ms_{big}")
        cells += [fmt(ms / ref_dc if ms and ref_dc else None, 2), fmt(ms / ref_paper if ms and ref_paper else None, 2)]
        if gpu:
            cells += [fmt(r.get("gpu_ms_fp32")), fmt(r.get("gpu_ms_fp16")), fmt(r.get("gpu_peak_mb_fp32"), 0)]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--sizes", type=int, nargs="+", default=[256, 512])
    parser.add_argument("--models", nargs="+", default=DEFAULT_MODELS)
    parser.add_argument("--budget", type=float, default=2.0, help="seconds of timed GPU runs per model")
    parser.add_argument("--rounds", type=int, default=4, help="interleaved CPU rounds per size (best-of)")
    parser.add_argument("--out", type=Path, default=None, help="also write the rows as JSON (new file, never overwritten)")
    parser.add_argument("--child", help=argparse.SUPPRESS)
    args = parser.parse_args()

    if args.child:
        print(json.dumps(measure(args.child, args.sizes, args.budget, args.threads)))
        return
    if args.out is not None and args.out.exists():
        sys.exit(f"{args.out} exists: choose a new --out path (results are never overwritten)")
    started = time.perf_counter()
    load_before = os.getloadavg()[0]
    rows = []
    for name in args.models:
        cmd = [sys.executable, __file__, "--child", name, "--threads", str(args.threads), "--budget", str(args.budget),
               "--sizes", *map(str, args.sizes)]
        env = dict(os.environ, OMP_NUM_THREADS=str(args.threads))
        done = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT)
        if done.returncode:
            sys.exit(f"benchmark of {name} failed:\n{done.stderr[-3000:]}")
        rows.append(json.loads(done.stdout.strip().splitlines()[-1]))
        print(f"  {name}: FLOPs and memory done ({time.perf_counter() - started:.0f} s)", file=sys.stderr)
    latency = interleaved_latency(args.models, args.sizes, args.rounds, args.threads)
    for row in rows:
        row.update(latency[row["model"]])
    print(f"  latency done ({time.perf_counter() - started:.0f} s)", file=sys.stderr)
    print(f"# {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs visible, torch threads {args.threads}, "
          f"load average {load_before:.1f} -> {os.getloadavg()[0]:.1f}; batch 1, one frame per forward, "
          f"CPU ms = best of {args.rounds} interleaved rounds")
    print(table(rows, args.sizes))
    tiny = next((r for r in rows if "train_tiny_ms" in r), None)
    if tiny:
        print(f"\nmafusionnet_tiny forward+backward, batch 8 x 3 x 128 x 128 (a 3-step stack per call): {tiny['train_tiny_ms']:.0f} ms")
    print(f"\ntotal {time.perf_counter() - started:.0f} s")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        tmp = args.out.with_suffix(args.out.suffix + ".tmp")
        tmp.write_text(json.dumps(rows, indent=2))
        os.replace(tmp, args.out)


if __name__ == "__main__":
    main()
