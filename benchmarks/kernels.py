"""Benchmark: the compiled C kernels against torch.compile and numba versions of the same work.

    python benchmarks/kernels.py [--threads 2] [--repeat 9] [--part decode|sensor|heightfield|shading|shapes|all]

For the two kernels on the hot paths of a CLI run, the decoder (``_decode_kernel.c``:
one 1624x1240 4-step + 5-bit Gray + complementary uint8 scan, the input of
``benchmarks/decode.py``) and the image-formation stage (``_sensor_kernel.c``
``form_frames``: exposure, shot + read noise, 8-bit quantisation of 4 x 64 frames of
256 x 256, a render batch at the training size), it times:

- the C kernel (what the project runs), and the torch reference with the kernel off;
- ``torch.compile`` (inductor, CPU C++ codegen) of the torch reference;
- a numba ``@njit(parallel=True)`` port written here (the decoder's 4-step arithmetic
  and masks; the sensor stage with numba's own per-frame seeded normals).

The twin's three scene kernels (``--part heightfield|shading|shapes``) are timed on one
256 x 256 training scene of ``SyntheticFringeDataset``: ``TwinRenderer.geometry`` (ray
casting, ``_heightfield_kernel.c``), ``TwinRenderer.shade`` (``_shading_kernel.c``) and
``scenes.build_maps`` (object maps, ``_shapes_kernel.c``), each as the C kernel, with the
kernel off (torch), and as ``torch.compile`` of that torch path (no numba port); after the
steady-state calls on scene 0, the first call on each of two new scenes (where the compiled
path recompiles) is reported too, in the cold-cache process, with dynamo's count of graph breaks.

Steady-state times are wall-clock min / median over ``--repeat`` calls after a warm-up.
Start-up is what a CLI run pays before its first result: each variant runs once in a fresh
process (``--child``) that reports the import of the alternative's machinery, and the
first call (JIT or inductor compile included), with an empty compile cache ("cold") and
with the cache the previous process left ("cached").
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from src.structured_light import decode as D  # noqa: E402
from src.structured_light import decode_sequence  # noqa: E402

PERIOD, BITS = 40.0, 5
SENSOR_SHAPE = (4, 64, 256, 256)  # B, F, H, W
SHOT, READ = 0.6, 1.8  # gain * shot_noise, gain * read_noise (grey levels)


# ----------------------------------------------------------------------------- inputs
def decode_inputs(cache: Path) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(ps, gray, comp)`` uint8 ``(1, N, 1240, 1624)`` of benchmarks/decode.py's scan (kept in ``cache``)."""
    if not cache.exists():
        sys.path.insert(0, str(ROOT / "benchmarks"))
        from decode import make_scan

        scan = make_scan()
        np.savez(cache, ps=scan["ps"], gray=scan["gray"], comp=scan["comp"])
    data = np.load(cache)
    return tuple(torch.from_numpy(data[k])[None] for k in ("ps", "gray", "comp"))


def sensor_inputs() -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(s, a, emitted)``: shading and ambient ``(B, 1, H, W)`` grey levels, patterns ``(B, F, H, W)``."""
    g = torch.Generator().manual_seed(0)
    B, F, H, W = SENSOR_SHAPE
    return (torch.rand(B, 1, H, W, generator=g) * 300, torch.rand(B, 1, H, W, generator=g) * 20,
            torch.rand(B, F, H, W, generator=g))


# ----------------------------------------------------------------------------- torch.compile variants
def torch_decode(ps, gray, comp):
    """The project's torch path (kernel off): what torch.compile is given."""
    return decode_sequence(ps, gray, period=PERIOD, complementary=comp)


def torch_sensor(s, a, emitted):
    """The torch image formation (expose_into + finish) fused into one expression, normals drawn inside."""
    signal = torch.addcmul(a, s, emitted)
    sigma = (signal + READ * READ / SHOT).clamp(min=0).sqrt()
    noisy = signal + math.sqrt(SHOT) * sigma * torch.randn_like(signal)
    return noisy.round().clamp(0.0, 255.0) / 255.0


# ----------------------------------------------------------------------------- numba variants
def numba_kernels():
    """The numba ports (``benchmarks/_numba_ports.py``), imported only when asked: ``import numba`` is part of
    their start-up. ``NUMBA_CACHE_DIR`` set: compiled code is cached there."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import numba
    import _numba_ports

    numba.set_num_threads(torch.get_num_threads())
    return _numba_ports.decode4, _numba_ports.form_frames


def numba_decode_call(decode4, ps, gray, comp):
    (ci, cj), (sk, sl) = D._difference_rows(4, 0.0)
    H, W = ps.shape[-2:]
    out = [np.empty((H, W), np.float32), np.empty((H, W), np.float32), np.empty((H, W), np.int32),
           np.empty((H, W), np.float32), np.empty((H, W), np.float32), np.empty((H, W), np.bool_),
           np.empty((H, W), np.bool_)]
    level = D._integer_level(254.0 / 255.0, ps)
    decode4(ps[0].numpy(), gray[0].numpy(), comp[0].numpy(), ci, cj, sk, sl, np.float32(1.5), level,
            np.float32(D._below_two_pi(torch.float32)), *out)
    return out


def numba_sensor_call(form_frames, s, a, emitted):
    out = np.empty(emitted.shape, np.float32)
    form_frames(out, s.numpy(), a.numpy(), emitted.numpy(), np.array([11, 12, 13, 14], np.int64),
                np.float32(math.sqrt(SHOT)), np.float32(READ * READ / SHOT))
    return out


def c_sensor_call(s, a, emitted):
    from src.simulate import sensor
    from src.simulate.config import SimConfig

    cam = SimConfig.from_dict({"camera": {"shot_noise": SHOT, "read_noise": READ, "gain": 1.0}}).camera
    out = torch.empty_like(emitted)
    sensor.form_frames_native(out, s, a, emitted, [11, 12, 13, 14], 1.0, cam)
    return out


# ----------------------------------------------------------------------------- twin scene kernels
SCENE_PARTS = ("heightfield", "shading", "shapes")


def scene_stage(part: str):
    """``(kernel, stage, scenes)``: the registry entry of ``part``, its stage as ``stage(*args)`` and the
    ``args`` of three 256 x 256 scenes (plan, draws, maps and geometry built here; only the stage is timed)."""
    import copy

    from src.simulate.dataset import SyntheticFringeDataset
    from src.simulate.scenes import build_maps
    from src.utils.kernels import KERNELS

    ds = SyntheticFringeDataset("train", seed=1, size=(256, 256), n=3)
    r = ds.renderer
    scenes = []
    for i in range(3):
        plan, draws = r.plan(ds.seed, ds.index.scene("train", i))
        maps = [build_maps(plan, copy.deepcopy(draws), r.config)]
        if part == "heightfield":
            scenes.append(lambda plan=plan, maps=maps: ([plan], maps))
        elif part == "shading":
            geo = r.geometry([plan], maps)
            scenes.append(lambda plan=plan, maps=maps, geo=geo: ([plan], maps, geo))
        else:  # build_maps changes its draws: a fresh copy per call
            scenes.append(lambda plan=plan, draws=draws: (plan, copy.deepcopy(draws), r.config))
    stage = {"heightfield": r.geometry, "shading": r.shade, "shapes": build_maps}[part]
    return KERNELS[part], stage, scenes


def scene_variant(part: str, kind: str):
    """``(setup, new_scene)``: ``setup()`` returns the call on scene 0; ``new_scene(i)`` runs scene ``i``."""
    kernel, stage, scenes = scene_stage(part)
    fn = stage
    if kind == "c" and not kernel.available():
        raise RuntimeError(f"the {part} kernel is not built or is switched off")
    if kind not in ("c", "torch", "compile"):
        raise ValueError(f"no {kind} variant of {part}")

    def setup():
        nonlocal fn
        if kind != "c":
            kernel.set_enabled(False)
        if kind == "compile":
            fn = torch.compile(stage, dynamic=False)
        return lambda: fn(*scenes[0]())

    return setup, lambda i: fn(*scenes[i]())


# ----------------------------------------------------------------------------- one variant
def variant(name: str, cache: Path):
    """``(setup, call)`` of one variant: ``setup()`` imports/defines its machinery and returns the callable;
    its first call compiles (JIT/inductor)."""
    part, kind = name.split("-", 1)
    if part in SCENE_PARTS:
        return scene_variant(part, kind)
    if part == "decode":
        inputs = decode_inputs(cache)
        if kind == "c":
            return lambda: (lambda: torch_decode(*inputs)), inputs
        if kind == "torch":
            def setup():
                D.set_native_decode(False)
                return lambda: torch_decode(*inputs)
            return setup, inputs
        if kind == "compile":
            def setup():
                D.set_native_decode(False)
                fn = torch.compile(torch_decode, dynamic=False)
                return lambda: fn(*inputs)
            return setup, inputs
        if kind == "numba":
            def setup():
                decode4, _ = numba_kernels()
                return lambda: numba_decode_call(decode4, *inputs)
            return setup, inputs
    inputs = sensor_inputs()
    if kind == "c":
        return lambda: (lambda: c_sensor_call(*inputs)), inputs
    if kind == "torch":
        return lambda: (lambda: torch_sensor(*inputs)), inputs
    if kind == "compile":
        def setup():
            fn = torch.compile(torch_sensor, dynamic=False)
            return lambda: fn(*inputs)
        return setup, inputs
    if kind == "numba":
        def setup():
            _, form_frames = numba_kernels()
            return lambda: numba_sensor_call(form_frames, *inputs)
        return setup, inputs
    raise ValueError(f"unknown variant {name!r}")


def child(name: str, cache: Path, repeat: int) -> dict:
    setup, extra = variant(name, cache)
    t0 = time.perf_counter()
    call = setup()
    t1 = time.perf_counter()
    call()
    t2 = time.perf_counter()
    times = []
    for _ in range(repeat):
        a = time.perf_counter()
        call()
        times.append(time.perf_counter() - a)
    result = {"setup_s": t1 - t0, "first_call_s": t2 - t1, "min_ms": 1e3 * min(times),
              "median_ms": 1e3 * float(np.median(times))}
    if name.split("-")[0] in SCENE_PARTS:  # a new scene's first call: where torch.compile recompiles
        new = []
        for i in (1, 2):
            a = time.perf_counter()
            extra(i)
            new.append(time.perf_counter() - a)
        result["new_scene_s"] = new
    if name.endswith("-compile"):
        from torch._dynamo.utils import counters

        result["graph_breaks"] = sum(counters["graph_break"].values())
    return result


def run_child(name: str, cache: Path, repeat: int, threads: int, env: dict, timeout: float = 600) -> dict:
    cmd = [sys.executable, __file__, "--child", name, "--repeat", str(repeat), "--threads", str(threads),
           "--scan-cache", str(cache)]
    t0 = time.perf_counter()
    try:
        done = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, **env}, check=False,
                              timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"error": f"over {timeout:.0f} s"}
    wall = time.perf_counter() - t0
    if done.returncode:
        return {"error": done.stderr.strip().splitlines()[-1] if done.stderr.strip() else f"rc {done.returncode}"}
    result = json.loads(done.stdout.strip().splitlines()[-1])
    result["process_s"] = wall
    return result


def check_agreement(cache: Path) -> list[str]:
    """The alternatives compute the same thing: decode orders/masks equal the kernel's, sensor statistics match."""
    notes = []
    ps, gray, comp = decode_inputs(cache)
    ref = torch_decode(ps, gray, comp)
    decode4, form_frames = numba_kernels()
    phase, wrapped, order, modulation, background, saturated, valid = numba_decode_call(decode4, ps, gray, comp)
    same = (np.array_equal(order, ref.order[0].numpy()) and np.array_equal(valid, ref.valid[0].numpy())
            and np.array_equal(saturated, ref.saturated[0].numpy()))
    d = np.abs(wrapped - ref.wrapped[0].numpy())
    d = np.minimum(d, 2 * np.pi - d)
    notes.append(f"numba decode: order/valid/saturated equal to the C kernel's: {same}; max |wrapped diff| "
                 f"{d.max():.1e} rad (libm atan2 against the kernel's polynomial)")
    s, a, emitted = sensor_inputs()
    c = c_sensor_call(s, a, emitted)
    nb = numba_sensor_call(form_frames, s, a, emitted)
    expected = torch.round(torch.addcmul(a, s, emitted)).clamp(0, 255) / 255
    notes.append(f"sensor: mean |level - noise-free level|: C {float((c - expected).abs().mean()) * 255:.3f}, "
                 f"numba {float(np.abs(nb - expected.numpy()).mean()) * 255:.3f}, "
                 f"torch {float((torch_sensor(s, a, emitted) - expected).abs().mean()) * 255:.3f} grey levels")
    return notes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeat", type=int, default=9)
    parser.add_argument("--part", choices=("decode", "sensor", *SCENE_PARTS, "all"), default="all")
    parser.add_argument("--timeout", type=float, default=600, help="seconds per child process (a compile past it "
                        "is reported as such)")
    parser.add_argument("--child", default=None, help=argparse.SUPPRESS)
    parser.add_argument("--scan-cache", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    work = Path(tempfile.mkdtemp(prefix="shinyscan-kernels-"))
    cache = Path(args.scan_cache) if args.scan_cache else work / "scan.npz"
    if args.child:
        print(json.dumps(child(args.child, cache, args.repeat)))
        return
    parts = ("decode", "sensor", *SCENE_PARTS) if args.part == "all" else (args.part,)
    if {"decode", "sensor"} & set(parts):
        decode_inputs(cache)  # the scan once, for every child
    rows = []
    for part in parts:
        for kind in ("c", "torch", "compile") + (() if part in SCENE_PARTS else ("numba",)):
            name = f"{part}-{kind}"
            caches = {"compile": "TORCHINDUCTOR_CACHE_DIR", "numba": "NUMBA_CACHE_DIR"}
            if kind in caches:
                env = {caches[kind]: str(work / f"{name}-cache")}
                cold = run_child(name, cache, args.repeat, args.threads, env, args.timeout)
                cached = cold if "error" in cold else run_child(name, cache, args.repeat, args.threads, env,
                                                                args.timeout)
            else:
                cold = cached = run_child(name, cache, args.repeat, args.threads, {}, args.timeout)
            rows.append((name, cold, cached))
    print(f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, {args.threads} threads; "
          f"torch {torch.__version__}; load average {os.getloadavg()[0]:.1f}")
    print("start-up: setup (imports, torch.compile wrapping) + first call (JIT / inductor compile) - one steady call")
    print(f"{'variant':20} {'min ms':>8} {'median ms':>9} {'vs C':>6} {'start-up cold s':>16} {'start-up cached s':>18}")
    base = {}
    for name, cold, cached in rows:
        if "error" in cold or "error" in cached:
            print(f"{name:20} failed: {cold.get('error') or cached.get('error')}")
            continue
        part = name.split("-")[0]
        base.setdefault(part, cold["min_ms"])
        startup = lambda r: r["setup_s"] + r["first_call_s"] - r["min_ms"] / 1e3  # noqa: E731
        new = cold.get("new_scene_s")
        print(f"{name:20} {cached['min_ms']:8.1f} {cached['median_ms']:9.1f} {cached['min_ms'] / base[part]:6.2f} "
              f"{startup(cold):16.2f} {startup(cached):18.2f}"
              + (f"   first call on scenes 1, 2: {new[0]:.3f}, {new[1]:.3f} s" if new else "")
              + (f"   graph breaks {cold['graph_breaks']}" if "graph_breaks" in cold else ""))
    if not {"decode", "sensor"} & set(parts):
        return
    try:
        notes = check_agreement(cache)
    except ImportError as err:  # numba not installed: its rows above say so too
        notes = [f"agreement not checked: {err}"]
    for note in notes:
        print(note)


if __name__ == "__main__":
    main()
