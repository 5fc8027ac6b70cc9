"""Benchmark: digital-twin throughput, with a numpy reference and the training rate it must outpace.

    python benchmarks/simulate.py [--scenes 60] [--size 256] [--out outputs/benchmarks/simulate.json]
    python benchmarks/simulate.py --config wide [--configs-only]   # + the widened twin against the default
    python benchmarks/simulate.py --only-pathtraced [--pathtraced 3]    # the path-traced row alone

Every scene is rendered completely: both twins, every sequence (3-, 4-,
12-step, 5-bit Gray code + inverse + complementary, white, black = 32
frames each) and the exposure bracket (ps4 + gray at 2 more exposures), plus
truth and the NPR mask. Rows:

- ``torch 1 thread``: one process, ``torch.set_num_threads(1)``, with its page
  faults per scene; then uint8 frames in two fresh processes, with and without
  ``SHINYSCAN_RETAIN_HEAP=0`` (freed memory handed back to the OS,
  ``src/simulate/heap.py``);
- ``torch 2 workers``: a ``DataLoader`` with 2 worker processes of 1 thread
  each (how training consumes it: the 2-core figure), with float32 frames
  (the default) and with uint8 frames (``frames_dtype=torch.uint8``: a quarter
  of the bytes to hand from the worker to the main process);
- ``torch 2 threads``: one process with 2 intra-op threads;
- stage breakdown (1 thread, process CPU time, so other jobs on the machine
  barely move it) over the same scenes: plan + height maps, ray casting (+ hit
  points, normals, ids), shading, image formation; their sum bounds the 2-core
  rate from above (``cpu_bound_2_cores``);
- ``numpy reference``: the image-formation stage written in plain numpy
  (``src/simulate/reference.py``) on the same shading maps, against the
  compiled stage (``src/simulate/_sensor_kernel.c``, what CPU renders use) and
  the torch stage (GPU renders, installs without a C compiler), all 1 thread;
  likewise the compiled object maps (``_shapes_kernel.c``), ray caster
  (``_heightfield_kernel.c``) and shading (``_shading_kernel.c``) against the
  torch ones;
- ``--config NAME`` (repeatable): each ``conf/simulate/NAME.yaml`` against
  ``default`` in the same run, process CPU ms per complete scene and per
  scene of the training keys, 1 thread (``--configs-only``: just this row);
- GPU (when CUDA is available): batches of 32 scenes;
- training: the default training step (``conf/train.yaml``:
  ``RestorationModule.training_step`` with its net, loss and phase decoding,
  backward, optimiser step) on a real batch of ``data.batch_size`` crops of
  ``data.crop_size`` from twin scenes of the training data size
  (``conf/data/synthetic.yaml``), and the net's forward + backward alone;
  the generation/training ratio is training CPU time per scene over
  generation CPU time per scene, both on 1 thread (a conservative stand-in
  for 2 cores: generation scales linearly over worker processes, training
  over intra-op threads at best). Without ``src.models`` a stand-in conv net
  is timed and labelled as such.

- ``pathtraced`` (with Mitsuba installed, ``--pathtraced N`` scenes, 0 to skip):
  seconds per scan of the path-traced twin (``src/simulate/pathtraced``: both
  twins, every sequence, the bracket, truth; scene export included) at the
  configured samples per pixel, and the fast twin's seconds for the same scenes
  with the bracket of every sequence (what scan export renders) in the same
  run, 2 threads each; the floor is 60 s per 256x256 scan on 2 cores.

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


def render_rate_single(size: int, scenes: int, threads: int, faults: dict | None = None,
                       frames_dtype: torch.dtype = torch.float32) -> float:
    """Scenes/s in this process; ``faults``: gets ``per_scene``, the page faults of one scene (all timings)."""
    import resource

    from src.simulate.dataset import SyntheticFringeDataset

    old = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        ds = SyntheticFringeDataset("train", seed=0, size=(size, size), n=10_000, frames_dtype=frames_dtype)
        ds[scenes]  # warm-up outside the count
        before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        def render_all():  # each sample dropped before the next, as a training loop consumes them
            for i in range(scenes):
                ds[i]

        rate = _rate(render_all, scenes)
        if faults is not None:
            faults["per_scene"] = (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) / (4 * scenes)
        return rate
    finally:
        torch.set_num_threads(old)


def render_rate_fresh_process(size: int, scenes: int, env: dict[str, str]) -> dict:
    """``render_rate_single`` (1 thread, uint8 frames) in a new interpreter with ``env`` added (settings
    read once per process)."""
    import subprocess

    code = (f"import json, sys, torch; sys.path.insert(0, {str(ROOT / 'benchmarks')!r}); import simulate as b; "
            f"f = {{}}; r = b.render_rate_single({size}, {scenes}, 1, f, torch.uint8); "
            f"print(json.dumps({{'rate': r, 'faults': f['per_scene']}}))")
    out = subprocess.run([sys.executable, "-c", code], env={**os.environ, **env}, capture_output=True, text=True,
                         check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _worker_init(_):
    torch.set_num_threads(1)


def render_rate_workers(size: int, scenes: int, workers: int, frames_dtype: torch.dtype = torch.float32) -> float:
    from torch.utils.data import DataLoader

    from src.simulate.dataset import SyntheticFringeDataset

    ds = SyntheticFringeDataset("train", seed=0, size=(size, size), n=10_000, frames_dtype=frames_dtype)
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
    """Per-scene milliseconds of each stage (1 thread, process CPU time) and the references.

    The same scenes as the rate rows (training split, indices 0..scenes-1; scene
    cost varies with the objects, so a few scenes are not representative).
    """
    from src.simulate import heightfield, sensor, shading, shapes
    from src.simulate.dataset import SyntheticFringeDataset
    from src.simulate.reference import form_images_numpy
    from src.simulate.scenes import build_maps

    old = torch.get_num_threads()
    torch.set_num_threads(1)

    def off(switch):  # run fn with one compiled stage switched off (the torch reference / GPU path)
        def run(fn):
            previous = switch(False)
            try:
                return fn()
            finally:
                switch(previous)
        return run

    try:
        ds = SyntheticFringeDataset("train", seed=0, size=(size, size), n=scenes)
        r = ds.renderer
        keys = ("plan_maps", "ray_cast", "shading", "images", "numpy_images", "torch_images", "torch_ray_cast",
                "torch_shading", "torch_plan_maps")
        acc = dict.fromkeys(keys, 0.0)
        numpy_scenes = 0
        for i in range(scenes + 1):
            scene = ds.index.scene("train", i % scenes)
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
            if i < 4:  # the numpy stage is slow: a few scenes suffice
                arrays = {k: getattr(sh, k).numpy() for k in ("shiny", "shiny_ambient", "diffuse", "diffuse_ambient",
                                                              "projector_x")}
                form_images_numpy(arrays, r.config, np.random.default_rng(i))
                numpy_scenes += i > 0
            t5 = time.process_time()
            off(sensor.set_native_sensor)(lambda: r.form_images(sh, [i]))  # the torch image stage
            t6 = time.process_time()
            off(heightfield.set_native_rays)(lambda: r.geometry([plan], maps))  # the torch ray caster + surface
            t7 = time.process_time()
            off(shading.set_native_shading)(lambda: r.shade([plan], maps, geo))  # the torch shading
            t8 = time.process_time()
            off(shapes.set_native_shapes)(lambda: build_maps(*r.plan(0, scene), r.config))  # the torch object maps
            t9 = time.process_time()
            if i == 0:
                continue  # warm-up
            for key, dt in zip(keys, (t1 - t, t2 - t1, t3 - t2, t4 - t3, t5 - t4, t6 - t5, t7 - t6, t8 - t7, t9 - t8)):
                acc[key] += dt
        out = {k: 1e3 * v / scenes for k, v in acc.items() if k != "numpy_images"}
        out["numpy_images"] = 1e3 * acc["numpy_images"] / max(numpy_scenes, 1)
        out["images_kernel"] = sensor.native_available()
        out["rays_kernel"] = heightfield.native_available()
        out["shading_kernel"] = shading.native_available()
        out["shapes_kernel"] = shapes.native_available()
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


def _cpu_time(fn, repeats: int = 3) -> float:
    """Median process CPU seconds of ``fn()`` after a warm-up (robust to other jobs on the machine)."""
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.process_time()
        fn()
        times.append(time.process_time() - t0)
    return statistics.median(times)


def training_cost(train_size: int) -> dict:
    """CPU seconds (1 thread) of one default training step, and of generating its scenes.

    The step is ``RestorationModule.training_step`` of ``conf/train.yaml``
    (its net, loss and phase decoding) + backward + optimiser step on a real
    batch (``data.batch_size`` crops of ``data.crop_size`` from twin scenes of
    ``train_size``); the net alone (forward + backward) is reported too.
    Without ``src.models`` a stand-in conv net is timed and labelled so.
    """
    import warnings

    import yaml

    from src.simulate.dataset import SyntheticFringeDataset

    data = yaml.safe_load((ROOT / "conf/data/synthetic.yaml").read_text())
    batch_size, crop = int(data["batch_size"]), int(data["crop_size"])
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        ds = SyntheticFringeDataset("train", seed=0, size=(train_size, train_size), n=10_000)
        scene_s = _cpu_time(lambda: [ds[i] for i in range(batch_size)]) / batch_size
        keys = [k.replace("${data.sequence}", data["sequence"]) for k in data["keys"]]
        ds_keys = SyntheticFringeDataset("train", seed=0, size=(train_size, train_size), n=10_000, keys=keys)
        keys_s = _cpu_time(lambda: [ds_keys[i] for i in range(batch_size)]) / batch_size
        sample = ds.render_batch(range(batch_size))
        batch = {k: (v[..., :crop, :crop] if v.ndim >= 3 else v) for k, v in sample.items()}
        out = {"batch": batch_size, "crop": crop, "train_size": train_size, "generation_s_per_scene": scene_s,
               "keys": keys, "keys_generation_s_per_scene": keys_s}
        try:
            import hydra
            from hydra import compose, initialize_config_dir

            with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
                cfg = compose("train", overrides=["model.period=40"])
            module = hydra.utils.instantiate(cfg.model, _recursive_=False).train()
            optimizer = module.configure_optimizers()
            optimizer = optimizer["optimizer"] if isinstance(optimizer, dict) else optimizer
            optimizer = optimizer[0] if isinstance(optimizer, (list, tuple)) else optimizer
            keys = list(cfg.data["keys"])
            batch = {k: v for k, v in batch.items() if k in keys}

            def step():
                optimizer.zero_grad(set_to_none=True)
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")  # self.log() without a Trainer
                    module.training_step(batch, 0).backward()
                optimizer.step()

            frames = module._batch_frames(batch, module.input_key)
            phase = torch.rand(frames.shape[0], 1, crop, crop) * 6.28

            def net_only():
                module(frames, phase).mean().backward()

            out["net"] = f"{cfg.model.net._target_.rsplit('.', 1)[-1]} (conf/train.yaml: {cfg.model.sequence}, " \
                         f"frames={cfg.model.frames})"
            out["step_s"] = _cpu_time(step)
            out["net_forward_backward_s"] = _cpu_time(net_only)
            out["other_presets"] = {}
            for preset in ("mafusionnet_lite", "mafusionnet_paper"):  # the same batch through bigger nets
                with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
                    other = compose("train", overrides=[f"model={preset}", "model.period=40"])
                net = hydra.utils.instantiate(other.model, _recursive_=False).train()
                out["other_presets"][preset] = _cpu_time(lambda n=net: n(frames, phase).mean().backward(), repeats=1)
        except Exception as err:  # src.models missing or broken: a clearly labelled stand-in
            net = torch.nn.Sequential(torch.nn.Conv2d(3, 16, 3, padding=1), torch.nn.ReLU(),
                                      torch.nn.Conv2d(16, 3, 3, padding=1), torch.nn.Sigmoid())
            x = batch["shiny/ps3"]
            out["net"] = f"STAND-IN 2-layer conv net (src.models unavailable: {type(err).__name__}: {err})"
            out["step_s"] = out["net_forward_backward_s"] = _cpu_time(lambda: net(x).mean().backward())
        out["training_s_per_scene"] = out["step_s"] / batch_size
        out["ratio"] = out["training_s_per_scene"] / scene_s
        return out
    finally:
        torch.set_num_threads(old)


def simulate_config(name: str) -> dict:
    """``conf/simulate/NAME.yaml`` composed as Hydra composes ``simulate=NAME`` (its defaults list first)."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("generate", overrides=[f"simulate={name}"])
    return OmegaConf.to_container(cfg.simulate, resolve=True)


def config_costs(size: int, scenes: int, names: list[str]) -> dict:
    """Process CPU ms per scene (1 thread) of ``default`` and each config: complete scenes and training keys."""
    from src.simulate.dataset import SyntheticFringeDataset

    keys = ["shiny/ps3", "diffuse/ps3", "npr", "truth/mask", "shiny/gray", "shiny/gray_inverse", "shiny/complementary"]
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    out = {}
    try:
        for name in ["default", *names]:
            sim = simulate_config(name)
            row = {}
            for label, k in (("full", None), ("train_keys", keys)):
                ds = SyntheticFringeDataset("train", seed=0, size=(size, size), n=10_000, config=sim, keys=k)

                def render_all(ds=ds):
                    for i in range(scenes):
                        ds[i]

                row[label] = 1e3 * _cpu_time(render_all) / scenes
            out[name] = row
    finally:
        torch.set_num_threads(old)
    return out


def print_config_costs(costs: dict, size: int) -> None:
    base = costs["default"]
    for name, row in costs.items():
        print(f"simulate={name:8s} {row['full']:7.1f} ms CPU per {size}^2 scene ({row['full'] / base['full']:.2f}x "
              f"default), training keys {row['train_keys']:6.1f} ms ({row['train_keys'] / base['train_keys']:.2f}x), "
              f"1 thread")
def pathtraced_cost(size: int, scenes: int) -> dict | None:
    """Seconds per scan of both renderers on the same test scenes (2 threads); None without Mitsuba."""
    from src.simulate.config import SimConfig
    from src.simulate.pathtraced import PathTracedConfig, missing_reason

    if missing_reason() is not None:
        return None
    import yaml

    from src.simulate.pathtraced.render import PathTracedRenderer
    from src.simulate.render import TwinRenderer
    from src.simulate.seeding import SceneIndex

    conf = yaml.safe_load((ROOT / "conf/pathtraced/default.yaml").read_text())["render"]
    pt = PathTracedConfig.from_dict(conf)
    old = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        t0 = time.perf_counter()
        renderer = PathTracedRenderer(SimConfig(), pt, (size, size))
        setup = time.perf_counter() - t0
        ids = [SceneIndex().scene("test", i) for i in range(scenes)]
        times, cpu = [], []
        for scene in ids:
            t0, c0 = time.perf_counter(), time.process_time()
            renderer.render(0, scene)
            times.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
        fast = TwinRenderer(SimConfig(), (size, size))
        fast.render(0, ids[:1], bracket_full=True)  # warm-up
        t0, c0 = time.perf_counter(), time.process_time()
        for scene in ids:
            fast.render(0, [scene], bracket_full=True)
        fast_s = (time.perf_counter() - t0) / scenes
        fast_cpu = (time.process_time() - c0) / scenes
    finally:
        torch.set_num_threads(old)
    per_scan = statistics.median(times)
    return {"variant": renderer.variant, "spp": pt.spp, "max_depth": pt.max_depth, "scenes": scenes,
            "setup_s": setup, "s_per_scan": per_scan, "all_s": times, "cpu_s_per_scan": statistics.median(cpu),
            "fast_s_per_scan": fast_s, "fast_cpu_s_per_scan": fast_cpu, "ratio": per_scan / fast_s,
            "cpu_ratio": statistics.median(cpu) / fast_cpu, "load_average": os.getloadavg()[0]}


def _print_pathtraced(p: dict | None, size: int) -> None:
    if p is None:
        print("pathtraced: Mitsuba not installed (pip install -e \".[pathtraced]\")")
        return
    print(f"pathtraced ({p['variant']}, {p['spp']} spp, max_depth {p['max_depth']}, 2 threads): "
          f"{p['s_per_scan']:.1f} s per {size}^2 scan (median of {p['scenes']}; {p['cpu_s_per_scan']:.1f} s CPU, "
          f"so {p['cpu_s_per_scan'] / 2:.1f} s on 2 idle cores; set-up {p['setup_s']:.1f} s); fast twin "
          f"{p['fast_s_per_scan']:.3f} s ({p['fast_cpu_s_per_scan']:.3f} s CPU) on the same scans -> "
          f"{p['ratio']:.0f}x wall, {p['cpu_ratio']:.0f}x CPU (load average {p['load_average']:.1f})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenes", type=int, default=40, help="scenes per timing")
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--train-size", type=int, default=None, help="data size of the training config (default: conf)")
    parser.add_argument("--out", default=str(ROOT / "outputs/benchmarks/simulate.json"))
    parser.add_argument("--config", action="append", default=[], help="conf/simulate/NAME.yaml to time against default")
    parser.add_argument("--configs-only", action="store_true", help="only the --config row")
    parser.add_argument("--pathtraced", type=int, default=2, help="path-traced scenes to time (0: skip)")
    parser.add_argument("--only-pathtraced", action="store_true", help="time the path-traced row only")
    args = parser.parse_args()
    if args.configs_only:
        if not args.config:
            parser.error("--configs-only needs --config NAME")
        print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} logical CPUs, torch "
              f"{torch.__version__}; load average {os.getloadavg()[0]:.1f}")
        print_config_costs(config_costs(args.size, args.scenes, args.config), args.size)
        return
    if args.only_pathtraced:
        p = pathtraced_cost(args.size, max(1, args.pathtraced))
        _print_pathtraced(p, args.size)
        print(json.dumps(p))
        return
    import yaml

    train_size = args.train_size or int(yaml.safe_load((ROOT / "conf/data/synthetic.yaml").read_text())["scenes"]["size"][0])
    res: dict = {"machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} logical CPUs, "
                            f"torch {torch.__version__}", "size": args.size, "scenes": args.scenes}
    print(f"machine: {res['machine']}; load average {os.getloadavg()[0]:.1f}")
    faults: dict = {}
    res["torch_1_thread"] = render_rate_single(args.size, args.scenes, 1, faults)
    res["page_faults_per_scene"] = faults["per_scene"]
    print(f"torch 1 thread   {res['torch_1_thread']:6.1f} scenes/s at {args.size}^2 "
          f"({faults['per_scene']:.0f} page faults per scene)")
    on = res["torch_1_thread_uint8"] = render_rate_fresh_process(args.size, args.scenes, {})
    off = res["torch_1_thread_uint8_heap_returned"] = render_rate_fresh_process(
        args.size, args.scenes, {"SHINYSCAN_RETAIN_HEAP": "0"})
    print(f"torch 1 thread   {on['rate']:6.1f} scenes/s at {args.size}^2, uint8 frames ({on['faults']:.0f} page faults "
          f"per scene); {off['rate']:.1f} with SHINYSCAN_RETAIN_HEAP=0 ({off['faults']:.0f}): heap reuse "
          f"{on['rate'] / off['rate']:.2f}x")
    res["torch_2_workers"] = render_rate_workers(args.size, args.scenes, 2)
    print(f"torch 2 workers  {res['torch_2_workers']:6.1f} scenes/s at {args.size}^2 (float32 frames)")
    res["torch_2_workers_uint8"] = render_rate_workers(args.size, args.scenes, 2, torch.uint8)
    print(f"torch 2 workers  {res['torch_2_workers_uint8']:6.1f} scenes/s at {args.size}^2 (uint8 frames, "
          f"frames_dtype=torch.uint8)")
    res["torch_2_threads"] = render_rate_single(args.size, args.scenes, 2)
    print(f"torch 2 threads  {res['torch_2_threads']:6.1f} scenes/s at {args.size}^2")
    res["stages_ms"] = stages(args.size, args.scenes)
    st = res["stages_ms"]
    res["cpu_ms_per_scene"] = sum(st[k] for k in ("plan_maps", "ray_cast", "shading", "images"))
    res["cpu_bound_2_cores"] = 2000.0 / res["cpu_ms_per_scene"]
    print("stages (CPU ms/scene, 1 thread): " + ", ".join(f"{k} {st[k]:.1f}" for k in ("plan_maps", "ray_cast", "shading", "images")))
    stage = "compiled kernel" if st["images_kernel"] else "torch, kernel not built"
    print(f"image stage ({stage}) {st['images']:.1f} ms; torch stage {st['torch_images']:.1f} ms "
          f"({st['torch_images'] / st['images']:.1f}x); numpy reference {st['numpy_images']:.1f} ms "
          f"({st['numpy_images'] / st['images']:.1f}x)")
    maps_kind = "compiled kernel" if st["shapes_kernel"] else "torch, kernel not built"
    print(f"plan + object maps ({maps_kind}) {st['plan_maps']:.1f} ms; torch {st['torch_plan_maps']:.1f} ms "
          f"({st['torch_plan_maps'] / st['plan_maps']:.1f}x)")
    rays = "compiled kernel" if st["rays_kernel"] else "torch, kernel not built"
    print(f"ray casting + surface ({rays}) {st['ray_cast']:.1f} ms; torch {st['torch_ray_cast']:.1f} ms "
          f"({st['torch_ray_cast'] / st['ray_cast']:.1f}x)")
    kind = "compiled kernel" if st["shading_kernel"] else "torch, kernel not built"
    print(f"shading ({kind}) {st['shading']:.1f} ms; torch shading {st['torch_shading']:.1f} ms "
          f"({st['torch_shading'] / st['shading']:.1f}x)")
    print(f"CPU time {res['cpu_ms_per_scene']:.1f} ms/scene -> {res['cpu_bound_2_cores']:.1f} scenes/s on 2 idle cores")
    if args.config:
        res["configs_ms"] = config_costs(args.size, args.scenes, args.config)
        print_config_costs(res["configs_ms"], args.size)
    res["gpu"] = gpu_rate(args.size)
    print("GPU: " + (f"{res['gpu']['scenes_per_s']:.1f} scenes/s ({res['gpu']['gpu']}, batch 32)"
                     if res["gpu"] else "no CUDA device here"))
    if args.pathtraced > 0:
        res["pathtraced"] = pathtraced_cost(args.size, args.pathtraced)
        _print_pathtraced(res["pathtraced"], args.size)
    res["training"] = training_cost(train_size)
    t = res["training"]
    res["generation_to_training"] = t["ratio"]
    print(f"training step ({t['net']}, batch {t['batch']} crops {t['crop']}^2 of {train_size}^2 scenes, 1 thread): "
          f"{1e3 * t['step_s']:.0f} ms CPU (net forward+backward alone {1e3 * t['net_forward_backward_s']:.0f} ms) = "
          f"{1e3 * t['training_s_per_scene']:.1f} ms per scene; generating a {train_size}^2 scene: "
          f"{1e3 * t['generation_s_per_scene']:.1f} ms CPU -> generation/training ratio {t['ratio']:.2f}")
    for preset, sec in t.get("other_presets", {}).items():
        print(f"  {preset}: forward+backward {1e3 * sec:.0f} ms CPU per batch -> ratio "
              f"{sec / t['batch'] / t['generation_s_per_scene']:.1f} (net alone)")
    if "keys_generation_s_per_scene" in t:
        print(f"  rendering only the training keys: {1e3 * t['keys_generation_s_per_scene']:.1f} ms per scene -> "
              f"ratio {t['training_s_per_scene'] / t['keys_generation_s_per_scene']:.2f}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.", dir=out.parent)
    with os.fdopen(fd, "w") as f:
        json.dump(res, f, indent=1)
    os.replace(tmp, out)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
