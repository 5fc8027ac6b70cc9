"""Benchmark: decode a 1624x1240 4-step + 5-bit Gray + complementary scan on the CPU.

    python benchmarks/decode.py [--threads 2] [--repeat 15] [--opencv-pixels 20000]

Builds one synthetic 8-bit scan with the project's own pattern and geometry code (tilted
plane + sphere, albedo texture, a specular blob that saturates, projector shadow, sensor
noise), then times, per scan:

(a) ``src.structured_light.decode_sequence`` on the uint8 frames: the compiled fused decoder
    (``_decode_kernel.c``, what 8-bit CPU scans use), its torch path (what float, 16-bit and
    GPU input use; ``set_native_decode(False)``), and with the Gray-code reliability rule and
    spatial order repair that training and eval use (``min_gray_contrast=2, order_repair=True``;
    not part of the floor, which is plain docs/scan_format.md decoding);
(b) a plain numpy implementation of the same docs/scan_format.md decoding (written below);
(c) OpenCV-contrib ``cv2.structured_light`` where it has an equivalent:
    - ``SinusoidalPattern`` PSP (3-step only) ``computePhaseMap``: wrapped phase + shadow mask,
      compared with (a)'s wrapped phase + modulation of a 3-step sequence of the same size;
      it fails at 1624x1240 (DFT ROI assertion), so both run at 1600x1200;
    - ``GrayCodePattern.getProjPixel``: OpenCV's only camera-side Gray decoder, one pixel per
      call (its ``decode`` is stereo-only); its column + row Gray code (42 images at
      1280x720) is decoded on a random sample of pixels and extrapolated to the full image.

Times are wall-clock, min and median over ``--repeat`` runs after a warm-up.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from src.structured_light import (  # noqa: E402
    DecodeOptions,
    PinholeModel,
    Rig,
    camera_rays,
    complementary_intensity,
    decode_sequence,
    gray_code_intensity,
    modulation,
    phase_shift_intensity,
    project,
    wrapped_phase,
)

CAMERA = (1624, 1240)
PROJECTOR = (1280, 720)
PERIOD, BITS, STEPS = 40.0, 5, 4
PROJECTOR_CENTRE = torch.tensor([150.0, 0.0, 0.0], dtype=torch.float64)  # camera frame, mm


# ----------------------------------------------------------------------------- synthetic scan
def make_rig() -> Rig:
    cam = PinholeModel(
        torch.tensor([[2650.0, 0, 811.5], [0, 2650.0, 619.5], [0, 0, 1]]),
        torch.tensor([-0.09, 0.12, 3e-4, -2e-4, 0.0]), CAMERA, "camera",
    )
    proj = PinholeModel(
        torch.tensor([[1300.0, 0, 639.5], [0, 1300.0, 360.0], [0, 0, 1]]),
        torch.tensor([0.03, -0.01, 0, 0, 0]), PROJECTOR, "projector",
    )
    a = math.radians(15.0)
    R = torch.tensor([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]], dtype=torch.float64)
    return Rig(cam, proj, R, -R @ PROJECTOR_CENTRE)


def make_scan(seed: int = 0) -> dict[str, np.ndarray]:
    """uint8 frames (N, H, W) of one scan plus the true projector column (H, W)."""
    rig = make_rig()
    rays = camera_rays(rig.camera)
    d = rays
    n = torch.tensor([0.15, -0.1, 1.0], dtype=torch.float64)
    t_plane = 560.0 / (d @ n)
    centre, r = torch.tensor([10.0, 15.0, 500.0], dtype=torch.float64), 60.0
    b = d @ centre
    dd = (d * d).sum(-1)
    disc = b * b - dd * ((centre * centre).sum() - r * r)
    t_sph = (b - disc.clamp(min=0).sqrt()) / dd
    on_sphere = disc > 0
    t = torch.where(on_sphere, t_sph, t_plane)
    X = t[..., None] * d
    uv = project(rig.projector, X, rig.R, rig.T)
    x, y = uv[..., 0], uv[..., 1]
    # Projector shadow: the sphere blocks the segment from the projector to a plane point.
    seg = X - PROJECTOR_CENTRE
    oc = PROJECTOR_CENTRE - centre
    qa, qb, qc = (seg * seg).sum(-1), (seg * oc).sum(-1), (oc * oc).sum() - r * r
    qdisc = qb * qb - qa * qc
    s_hit = (-qb - qdisc.clamp(min=0).sqrt()) / qa
    shadow = ~on_sphere & (qdisc > 0) & (s_hit > 0) & (s_hit < 1)
    lit = (x >= 0) & (x <= PROJECTOR[0] - 1) & (y >= 0) & (y <= PROJECTOR[1] - 1) & ~shadow
    gen = torch.Generator().manual_seed(seed)
    h, w = CAMERA[1], CAMERA[0]
    vv, uu = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij")
    albedo = 0.55 + 0.3 * torch.sin(uu / 97.0) * torch.cos(vv / 61.0)
    # Specular blob on the sphere: 2.5x gain, saturates the bright fringes.
    blob = torch.exp(-(((uu - 780) / 70) ** 2 + ((vv - 600) / 55) ** 2)) * on_sphere
    gain = albedo * (1 + 1.5 * blob) * lit
    ambient = 0.04

    def capture(pattern: torch.Tensor) -> np.ndarray:
        img = (ambient + 0.9 * gain * torch.nan_to_num(pattern)) * 255
        img = img + torch.randn(img.shape, generator=gen, dtype=torch.float64) * 1.2
        return img.round().clamp(0, 255).to(torch.uint8).numpy()

    xs = torch.where(lit, x, torch.zeros_like(x))
    return dict(
        ps=capture(phase_shift_intensity(xs, STEPS, PERIOD)),
        ps3=capture(phase_shift_intensity(xs, 3, PERIOD)),
        gray=capture(gray_code_intensity(xs, BITS, PERIOD)),
        comp=capture(complementary_intensity(xs, BITS, PERIOD)[None]),
        x=torch.where(lit, x, torch.full_like(x, float("nan"))).numpy(),
        y=y.numpy(),
        lit=lit.numpy(),
        gain=gain.numpy(),
    )


# ----------------------------------------------------------------------------- numpy reference
def numpy_decode(ps: np.ndarray, gray: np.ndarray, comp: np.ndarray, min_modulation=1.5, saturated_at=254):
    """Plain numpy decoding of docs/scan_format.md in grey levels.

    (N,H,W), (bits,H,W), (1,H,W) uint8 -> absolute phase (NaN where invalid), valid.
    """
    frames = ps.astype(np.float64)
    n = frames.shape[0]
    d = 2 * np.pi * np.arange(n) / n
    s = np.tensordot(np.sin(d), frames, axes=1)
    c = np.tensordot(np.cos(d), frames, axes=1)
    wrapped = np.mod(np.arctan2(-s, c), 2 * np.pi)
    mod = 2.0 / n * np.sqrt(s**2 + c**2)
    bg = frames.mean(axis=0)
    bits = gray > bg
    cbit = comp[0] > bg
    # Gray -> binary, MSB first, then the complementary bit as the LSB of bits+1.
    b = bits[0].astype(np.int64)
    k = b.copy()
    for i in range(1, bits.shape[0]):
        b = b ^ bits[i]
        k = 2 * k + b
    m = 2 * k + (b ^ cbit)
    k2 = (m + 1) // 2
    order = np.where(wrapped < np.pi / 2, k2, np.where(wrapped > 3 * np.pi / 2, k2 - 1, k))
    phase = wrapped + 2 * np.pi * order
    valid = (mod >= min_modulation) & ~(ps >= saturated_at).any(axis=0)
    return np.where(valid, phase, np.nan), valid


# ----------------------------------------------------------------------------- OpenCV
def opencv_psp(images: list[np.ndarray], width: int, height: int):
    import cv2

    p = cv2.structured_light_SinusoidalPattern_Params()
    p.width, p.height, p.nbrOfPeriods = width, height, int(PROJECTOR[0] / PERIOD)
    p.setMarkers, p.horizontal, p.methodId = False, False, cv2.structured_light.PSP
    p.shiftValue = float(2 * np.pi / 3)
    pattern = cv2.structured_light.SinusoidalPattern_create(p)
    return lambda: pattern.computePhaseMap(images)


def opencv_gray_sample(scan: dict, pixels: int, seed: int = 0):
    """Time getProjPixel over a random sample of lit pixels; returns (s per pixel, accuracy)."""
    import cv2

    graycode = cv2.structured_light.GrayCodePattern_create(*PROJECTOR)
    ok, patterns = graycode.generate()
    count = graycode.getNumberOfPatternImages()
    assert ok and len(patterns) == count
    rng = np.random.default_rng(seed)
    ys, xs = np.nonzero(scan["lit"] & (scan["gain"] > 0.2))
    pick = rng.choice(len(ys), size=min(pixels, len(ys)), replace=False)
    ys, xs = ys[pick], xs[pick]
    # Camera images: each pattern sampled at the nearest projector pixel of every camera pixel.
    px = np.clip(np.round(np.nan_to_num(scan["x"])), 0, PROJECTOR[0] - 1).astype(np.int64)
    py = np.clip(np.round(scan["y"]), 0, PROJECTOR[1] - 1).astype(np.int64)
    images = []
    for pat in patterns:
        img = (10 + 0.9 * scan["gain"] * pat[py, px]).clip(0, 255).astype(np.uint8)
        images.append(np.ascontiguousarray(img))
    start = time.perf_counter()
    hits = 0
    for yy, xx in zip(ys.tolist(), xs.tolist()):
        failed, proj = graycode.getProjPixel(images, xx, yy)  # returns True on *failure*
        if not failed and abs(proj[0] - px[yy, xx]) <= 0 and abs(proj[1] - py[yy, xx]) <= 0:
            hits += 1
    per_pixel = (time.perf_counter() - start) / len(ys)
    return per_pixel, hits / len(ys), count


# ----------------------------------------------------------------------------- timing
def timed(fn, repeat: int) -> tuple[float, float, float]:
    """(min wall ms, median wall ms, min process CPU ms): CPU time is what a shared,
    loaded machine distorts least."""
    fn()  # warm-up
    walls, cpus = [], []
    for _ in range(repeat):
        c0, t0 = time.process_time(), time.perf_counter()
        fn()
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    walls.sort()
    return walls[0] * 1e3, walls[len(walls) // 2] * 1e3, min(cpus) * 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--threads", type=int, default=2, help="torch/OpenCV threads for (a) and (c)")
    ap.add_argument("--repeat", type=int, default=30)
    ap.add_argument("--opencv-pixels", type=int, default=20000, help="pixels sampled for getProjPixel (0: skip)")
    args = ap.parse_args()

    from rich.console import Console
    from rich.table import Table

    console = Console(width=150)
    load0 = os.getloadavg()
    console.print(f"building the synthetic {CAMERA[0]}x{CAMERA[1]} scan ...")
    scan = make_scan()
    ps, gray, comp = (torch.from_numpy(scan[k])[None] for k in ("ps", "gray", "comp"))

    torch.set_num_threads(args.threads)
    res = decode_sequence(ps, gray, period=PERIOD, complementary=comp)
    ref_phase, ref_valid = numpy_decode(scan["ps"], scan["gray"], scan["comp"])
    truth = 2 * np.pi * scan["x"] / PERIOD
    ours = res.phase[0].numpy()
    both = res.valid[0].numpy() & ref_valid
    differ = res.valid[0].numpy() != ref_valid
    ties = float(np.abs(res.modulation[0].numpy()[differ] * 255 - 1.5).max()) < 1e-4 if differ.any() else True
    max_diff = float(np.abs(ours[both] - ref_phase[both]).max())
    lit_valid = res.valid[0].numpy() & scan["lit"]
    accurate = float((np.abs(ours - truth)[lit_valid] < 0.1).mean())
    coverage = float(lit_valid.sum() / scan["lit"].sum())

    from src.structured_light.decode import native_available, set_native_decode

    kernel = "compiled kernel" if native_available() else "torch path: kernel not built"
    rows = []
    for threads in sorted({args.threads, 1}, reverse=True):
        torch.set_num_threads(threads)
        t = timed(lambda: decode_sequence(ps, gray, period=PERIOD, complementary=comp), args.repeat)
        rows.append((f"(a) project decode_sequence, uint8 in ({kernel}), {threads} thread(s)", "1624x1240", *t))
    torch.set_num_threads(args.threads)
    if native_available():
        previous = set_native_decode(False)
        t = timed(lambda: decode_sequence(ps, gray, period=PERIOD, complementary=comp), args.repeat)
        set_native_decode(previous)
        rows.append((f"(a) project, uint8 in, torch path (kernel off), {args.threads} thread(s)", "1624x1240", *t))
    psf, grayf, compf = ps.float() / 255, gray.float() / 255, comp.float() / 255
    t = timed(lambda: decode_sequence(psf, grayf, period=PERIOD, complementary=compf), args.repeat)
    rows.append((f"(a) project, float32 in [0,1], {args.threads} thread(s)", "1624x1240", *t))
    t = timed(lambda: decode_sequence(ps, gray, period=PERIOD, complementary=comp, options=DecodeOptions(saturated="fit")), max(3, args.repeat // 3))
    rows.append((f"(a) project, saturation-aware LS, {args.threads} thread(s)", "1624x1240", *t))
    repair = DecodeOptions(min_gray_contrast=2.0, order_repair=True)
    t = timed(lambda: decode_sequence(ps, gray, period=PERIOD, complementary=comp, options=repair), max(3, args.repeat // 3))
    rows.append((f"(a) project + Gray reliability + order repair, {args.threads} thread(s)", "1624x1240", *t))
    # Order repair's own worst shape: two large unreliable regions far apart (highlights at
    # opposite corners), every pixel of them repaired ring by ring.
    from src.structured_light.order_repair import repair_order

    true = res.phase.nan_to_num(0.0)
    blobs = torch.ones_like(res.valid)
    blobs[0, 50:350, 50:350] = False
    blobs[0, 900:1200, 1300:1600] = False
    t = timed(lambda: repair_order(true, res.wrapped, blobs), max(3, args.repeat // 3))
    rows.append((f"(a) repair_order alone, two 300x300 unreliable blobs, {args.threads} thread(s)", "1624x1240", *t))
    numpy_t = timed(lambda: numpy_decode(scan["ps"], scan["gray"], scan["comp"]), max(5, args.repeat // 2))
    rows.append(("(b) numpy reference (float64, grey levels)", "1624x1240", *numpy_t))
    ours_t = rows[0][2]

    notes = []
    try:
        import cv2

        cv2.setNumThreads(args.threads)
        w, h = 1600, 1200
        ps3 = [np.ascontiguousarray(im[:h, :w]) for im in scan["ps3"]]
        t_psp = timed(opencv_psp(ps3, w, h), max(3, args.repeat // 3))
        rows.append((f"(c) OpenCV SinusoidalPattern PSP computePhaseMap (3-step), {args.threads} thr", "1600x1200", *t_psp))
        ps3_t = torch.from_numpy(np.stack(ps3))[None]
        t_our3 = timed(lambda: (wrapped_phase(ps3_t), modulation(ps3_t)), args.repeat)
        rows.append((f"(a) project wrapped_phase + modulation (3-step), {args.threads} thr", "1600x1200", *t_our3))
        notes.append(f"PSP ratio (OpenCV / project, same 1600x1200 3-step input): {t_psp[0] / t_our3[0]:.0f}x")
        if args.opencv_pixels:
            per_px, acc, count = opencv_gray_sample(scan, args.opencv_pixels)
            full = per_px * CAMERA[0] * CAMERA[1] * 1e3
            rows.append((f"(c) OpenCV GrayCodePattern.getProjPixel ({count} images), extrapolated", "1624x1240", full, full, full))
            notes.append(
                f"getProjPixel: {per_px * 1e6:.1f} us/pixel over {args.opencv_pixels} pixels "
                f"({acc:.1%} exact column+row), x {CAMERA[0] * CAMERA[1]} pixels"
            )
    except ImportError:
        notes.append("OpenCV-contrib not installed: (c) skipped")

    table = Table(title=f"Decoding one scan on the CPU ({platform.processor() or platform.machine()}, {os.cpu_count()} cores)")
    for col in ("implementation", "image", "wall min ms", "wall median ms", "CPU min ms", "wall min / (a)"):
        table.add_column(col, justify="left" if col in ("implementation", "image") else "right")
    for name, size, tmin, tmed, tcpu in rows:
        table.add_row(name, size, f"{tmin:.1f}", f"{tmed:.1f}", f"{tcpu:.1f}", f"{tmin / ours_t:.1f}")
    console.print(table)
    one = next(r for r in rows if "1 thread" in r[0])
    console.print(
        f"(b) / (a) wall min: {numpy_t[0] / ours_t:.1f}x at {args.threads} threads, {numpy_t[0] / one[2]:.1f}x at 1 thread; "
        f"CPU time (b) / (a, 1 thread): {numpy_t[2] / one[4]:.1f}x"
    )
    for note in notes:
        console.print(note)
    console.print(
        f"agreement with numpy: valid masks differ on {int(differ.sum())} pixels"
        f"{' (all exact ties B = 1.5 grey levels: numpy sin(pi) = 1.2e-16 rounds them below)' if ties else ''}, "
        f"max |phase diff| where both valid "
        f"{max_diff:.2e} rad; {coverage:.1%} of the {scan['lit'].mean():.0%} lit pixels valid, "
        f"{accurate:.3%} of those within 0.1 rad of the truth"
    )
    console.print(f"torch {torch.__version__}, numpy {np.__version__}, load average {load0} -> {os.getloadavg()}")
    floor_ok = ours_t <= 50 and numpy_t[0] / ours_t >= 10
    console.print(f"floor (<= 50 ms per scan on {args.threads} threads, >= 10x numpy): {'met' if floor_ok else 'MISSED'}")


if __name__ == "__main__":
    main()
