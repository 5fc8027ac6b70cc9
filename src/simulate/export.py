"""Twin samples as scan folders (docs/scan_format.md), with truth and calibration.

Each sample becomes ``<name>_shiny/`` (the metal capture, with the exposure
bracket as ``exposures``: every sequence again at each bracket time, file
names prefixed ``e<k>/``) and ``<name>_diffuse/`` (the matte-coated twin),
both written through ``structured_light.io.write_scan`` (temporary folder,
re-read, renamed into place). Folders that already exist are complete (the
write is atomic) and are skipped, so an interrupted export resumes.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from src.structured_light.io import Exposure, PhaseShiftSpec, Projector, Scan, write_scan

from .dataset import SyntheticFringeDataset

__all__ = ["export_scans", "sample_name", "to_scans"]


def sample_name(dataset: SyntheticFringeDataset, i: int, family: int) -> str:
    """``<split>_<i>_<family>``, e.g. ``test_0003_blade``."""
    names = list(dataset.families) + ["mesh"]
    return f"{dataset.split}_{i:04d}_{names[family] if 0 <= family < len(names) else 'scene'}"


_KINDS = ("gray", "gray_inverse", "complementary", "white", "black")


def _capture(frames: dict, steps: dict[str, int]) -> dict:
    """Capture fields from ``{sequence name: frames}`` (single images keep their leading 1 dropped)."""
    return {
        "phase_shift": {name: frames[name] for name in steps},
        "gray": frames["gray"],
        "gray_inverse": frames["gray_inverse"],
        "complementary": frames["complementary"][0],
        "white": frames["white"][0],
        "black": frames["black"][0],
    }


def to_scans(dataset: SyntheticFringeDataset, sample: dict) -> tuple[Scan, Scan]:
    """``(shiny, diffuse)`` :class:`Scan` objects of one sample rendered with ``bracket_full=True``."""
    cfg = dataset.config
    steps = dataset.sequence_steps
    sequences = {name: PhaseShiftSpec(period=dataset.period, offset=cfg.sequence.offset) for name in steps}
    pw, ph = dataset.rig.projector.size
    truth = {
        "phase": sample["truth/phase"].cpu().numpy().astype(np.float32),
        "depth": sample["truth/depth"].cpu().numpy().astype(np.float32),
        "mask": sample["truth/mask"].cpu().numpy().astype(bool),
    }
    common = dict(projector=Projector(width=pw, height=ph, axis="x"), sequences=sequences,
                  calibration=dataset.rig, truth=truth, bit_depth=8)
    exposures = []
    names = list(steps) + list(_KINDS)
    for e, t in enumerate(cfg.camera.bracket):
        frames = {name: sample[f"bracket_full/{name}"][e] for name in names}
        exposures.append(Exposure(time=float(t), prefix=f"e{e}/", **_capture(frames, steps)))
    shiny = Scan(**_capture({n: sample[f"shiny/{n}"] for n in names}, steps), exposures=exposures, **common)
    diffuse = Scan(**_capture({n: sample[f"diffuse/{n}"] for n in names}, steps), **common)
    return shiny, diffuse


def export_scans(dataset: SyntheticFringeDataset, directory: str | Path, indices: Sequence[int] | None = None,
                 log: Callable[[str], None] = print) -> list[Path]:
    """Write samples ``indices`` (default all) of ``dataset`` as scan folder pairs under ``directory``."""
    root = Path(directory)
    written = []
    for i in indices if indices is not None else range(len(dataset)):
        batch = dataset.render_batch([i], bracket_full=True)
        sample = {k: v[0] for k, v in batch.items()}
        name = sample_name(dataset, i, int(sample["family"]))
        shiny_dir, diffuse_dir = root / f"{name}_shiny", root / f"{name}_diffuse"
        if shiny_dir.exists() and diffuse_dir.exists():
            log(f"  {name}: exists, kept")
            written += [shiny_dir, diffuse_dir]
            continue
        shiny, diffuse = to_scans(dataset, sample)
        for folder, scan in ((shiny_dir, shiny), (diffuse_dir, diffuse)):
            if not folder.exists():
                write_scan(folder, scan)
        log(f"  {name}: {shiny_dir.name}, {diffuse_dir.name}")
        written += [shiny_dir, diffuse_dir]
    return written

