"""Benchmark: digital-twin throughput, with a numpy reference and the training rate it must outpace.

    python benchmarks/simulate.py [--scenes 60] [--size 256] [--out outputs/benchmarks/simulate.json]

Every scene is rendered completely: both twins, every sequence (3-, 4-,
12-step, 5-bit Gray code + inverse + complementary, white, black = 32
frames each) and the exposure bracket (ps4 + gray at 2 more exposures), plus
truth and the NPR mask. Rows:

- ``torch 1 thread``: one process, ``torch.set_num_threads(1)``;
- ``torch 2 workers``: a ``DataLoader`` with 2 worker processes of 1 thread
  each (how training consumes it: the 2-core figure);
- ``torch 2 threads``: one process with 2 intra-op threads;
- stage breakdown (1 thread): plan + height maps, ray casting, shading, image formation;
- ``numpy reference``: the image-formation stage written in plain numpy
  (``src/simulate/reference.py``) on the same shading maps, against the
  torch stage, both 1 thread;
- GPU (when CUDA is available): batches of 32 scenes;
- training: forward + backward + Adam step of the default training config's
  restoration net (``conf/train.yaml``: model ``mafusionnet_tiny``, ps3
  one frame per call, batch 8 crops of 96x96 with the phase input); the
  generation/training ratio compares scenes/s generated at the training
  data size (``conf/data/synthetic.yaml``: 128x128) on 2 workers with scenes/s
  trained on 2 threads. Without ``src.models`` a stand-in conv net is timed
  and labelled as such.

CPU rates are medians of repeated timings on a machine that other jobs may
share; the JSON keeps every figure.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import torch  # noqa: E402


def _rate(fn, count: int, repeats: int = 3) -> float:
    """Median items/s of ``fn()`` (which processes ``count`` items) after one warm-up."""
    fn()
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        rates.append(count / (time.perf_counter() - t0))
    return statistics.median(rates)


def render_rate_single(size: int, scenes: int, threads: int) -> float:
    from src.simulate.dataset import SyntheticFringeDataset

    old = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        ds = SyntheticFringeDataset("train", seed=0, size=(size, size), n=10_000)
        return _rate(lambda: [ds[i] for i in range(scenes)], scenes)
    finally:
        torch.set_num_threads(old)


def _worker_init(_):
    torch.set_num_threads(1)


def render_rate_workers(size: int, scenes: int, workers: int) -> float:
    from torch.utils.data import DataLoader

    from src.simulate.dataset import SyntheticFringeDataset

    ds = SyntheticFringeDataset("train", seed=0, size=(size, size), n=10_000)
    loader = DataLoader(ds, batch_size=None, num_workers=workers, worker_init_fn=_worker_init,
                        persistent_workers=True, prefetch_factor=4)
    it = iter(loader)
    for _ in range(2 * workers):  # start-up and warm-up
        next(it)
    rates = []
    for _ in range(3):
        t0 = time.perf_counter()
        for _ in range(scenes):
            next(it)
        rates.append(scenes / (time.perf_counter() - t0))
    del it, loader
    return statistics.median(rates)


def stages(size: int, scenes: int) -> dict:
    """Per-scene milliseconds of each stage (1 thread, process CPU time) and the numpy reference."""
    from src.simulate.dataset import SyntheticFringeDataset
    from src.simulate.reference import form_images_numpy
    from src.simulate.scenes import build_maps

    old = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        ds = SyntheticFringeDataset("train", seed=0, size=(size, size), n=scenes)
        r = ds.renderer
        acc = {"plan_maps": 0.0, "ray_cast": 0.0, "shading": 0.0, "images": 0.0, "numpy_images": 0.0}
        for i in range(scenes + 1):
            scene = ds.index.scene("train", i)
            t = time.process_time()
            plan, d = r.plan(0, scene)
            maps = [build_maps(plan, d, r.config)]
            t1 = time.process_time()
            geo = r.geometry([plan], maps)
            t2 = time.process_time()
            sh = r.shade([plan], maps, geo)
            t3 = time.process_time()
            r.form_images(sh, [i])
            t4 = time.process_time()
            arrays = {k: getattr(sh, k).numpy() for k in ("shiny", "shiny_ambient", "diffuse", "diffuse_ambient",
                                                          "projector_x")}
            if i < 3 or i == scenes:  # the numpy stage is slow: a few scenes suffice
                form_images_numpy(arrays, r.config, np.random.default_rng(i), r.bracket_index.numpy())
            t5 = time.process_time()
            if i == 0:
                continue  # warm-up
            for key, dt in zip(acc, (t1 - t, t2 - t1, t3 - t2, t4 - t3, t5 - t4)):
                acc[key] += dt
        out = {k: 1e3 * v / scenes for k, v in acc.items() if k != "numpy_images"}
        out["numpy_images"] = 1e3 * acc["numpy_images"] / 3
        return out
    finally:
        torch.set_num_threads(old)


def gpu_rate(size: int, batch: int = 32) -> dict | None:
    if not torch.cuda.is_available():
        return None
    from src.simulate.dataset import SyntheticFringeDataset

    ds = SyntheticFringeDataset("train", seed=0, size=(size, size), n=10_000, device="cuda")

    def run():
        ds.render_batch(range(batch))
        torch.cuda.synchronize()

    return {"gpu": torch.cuda.get_device_name(), "batch": batch, "scenes_per_s": _rate(run, batch)}


def training_rate(threads: int = 2) -> dict:
    """Scenes/s of the default training step (see module docstring)."""
    import yaml

    data = yaml.safe_load((ROOT / "conf/data/synthetic.yaml").read_text())
    batch, crop, sequence = int(data["batch_size"]), int(data["crop_size"]), data["sequence"]
    steps = int(sequence[2:])
    old = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        try:
            import hydra
            from hydra import compose, initialize_config_dir

            with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
                train_cfg = compose("train")
            net = hydra.utils.instantiate(train_cfg.model.net, channels=1, _convert_="all")
            label = f"{train_cfg.model.net._target_.rsplit('.', 1)[-1]} (conf/train.yaml default model)"
            phase = torch.rand(batch * steps, 1, crop, crop) * 6.28
        except Exception as err:  # src.models not there (yet): a clearly labelled stand-in
            net = torch.nn.Sequential(torch.nn.Conv2d(1, 16, 3, padding=1), torch.nn.ReLU(),
                                      torch.nn.Conv2d(16, 16, 3, padding=1), torch.nn.ReLU(),
                                      torch.nn.Conv2d(16, 1, 3, padding=1), torch.nn.Sigmoid())
            label = f"STAND-IN conv net (src.models unavailable: {type(err).__name__})"
            phase = None
        net.train()
        opt = torch.optim.Adam(net.parameters(), lr=1e-4)
        x = torch.rand(batch * steps, 1, crop, crop)
        y = torch.rand(batch * steps, 1, crop, crop)

        def step():
            opt.zero_grad(set_to_none=True)
            out = net(x, phase) if phase is not None else net(x)
            torch.nn.functional.mse_loss(out, y).backward()
            opt.step()

        rate = _rate(step, batch)
        return {"net": label, "batch": batch, "crop": crop, "sequence": sequence, "frames_per_step": batch * steps,
                "scenes_per_s": rate, "threads": threads}
    finally:
        torch.set_num_threads(old)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenes", type=int, default=40, help="scenes per timing")
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--train-size", type=int, default=None, help="data size of the training config (default: conf)")
    parser.add_argument("--out", default=str(ROOT / "outputs/benchmarks/simulate.json"))
    args = parser.parse_args()
    import yaml

    train_size = args.train_size or int(yaml.safe_load((ROOT / "conf/data/synthetic.yaml").read_text())["scenes"]["size"][0])
    res: dict = {"machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} logical CPUs, "
                            f"torch {torch.__version__}", "size": args.size, "scenes": args.scenes}
    print(f"machine: {res['machine']}; load average {os.getloadavg()[0]:.1f}")
    res["torch_1_thread"] = render_rate_single(args.size, args.scenes, 1)
    print(f"torch 1 thread   {res['torch_1_thread']:6.1f} scenes/s at {args.size}^2")
    res["torch_2_workers"] = render_rate_workers(args.size, args.scenes, 2)
    print(f"torch 2 workers  {res['torch_2_workers']:6.1f} scenes/s at {args.size}^2")
    res["torch_2_threads"] = render_rate_single(args.size, args.scenes, 2)
    print(f"torch 2 threads  {res['torch_2_threads']:6.1f} scenes/s at {args.size}^2")
    res["stages_ms"] = stages(args.size, max(8, args.scenes // 4))
    print("stages (ms/scene, 1 thread): " + ", ".join(f"{k} {v:.1f}" for k, v in res["stages_ms"].items()))
    res["gpu"] = gpu_rate(args.size)
    print("GPU: " + (f"{res['gpu']['scenes_per_s']:.1f} scenes/s ({res['gpu']['gpu']}, batch 32)"
                     if res["gpu"] else "no CUDA device here"))
    res["train_size"] = train_size
    res["generation_2_workers_train_size"] = render_rate_workers(train_size, args.scenes, 2)
    res["training"] = training_rate(2)
    res["generation_to_training"] = res["generation_2_workers_train_size"] / res["training"]["scenes_per_s"]
    print(f"training ({res['training']['net']}, batch {res['training']['batch']} x {res['training']['sequence']} "
          f"crops {res['training']['crop']}^2, 2 threads): {res['training']['scenes_per_s']:.1f} scenes/s; "
          f"generation at {train_size}^2 on 2 workers {res['generation_2_workers_train_size']:.1f} scenes/s; "
          f"ratio {res['generation_to_training']:.1f}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.", dir=out.parent)
    with os.fdopen(fd, "w") as f:
        json.dump(res, f, indent=1)
    os.replace(tmp, out)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
