"""``python -m src.generate renderer=pathtraced ...``: path-traced scan folders and the cached test suites.

- ``scans=DIR n=8 split=test seed=0 size=[256,256]``: ``DIR/<name>_shiny/`` and
  ``DIR/<name>_diffuse/`` scan folders (docs/scan_format.md, every sequence, the bracket,
  truth and calibration), through the fast twin's scan writer;
- ``suite=NAME``: every part of ``pathtraced.suites.NAME`` under
  ``<root>/<H>x<W>/``, with a ``suite.yaml`` recording what it was rendered
  with. Scan folders already there are complete (atomic writes) and are kept, so
  a second run costs nothing and an interrupted one resumes; a part rendered
  with other settings is refused rather than mixed.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any, Mapping

import yaml

from ..config import SimConfig
from ..export import export_scans, sample_name
from ..render import TwinRenderer
from ..seeding import SceneIndex
from .backend import MitsubaMissing
from .config import PathTracedConfig

__all__ = ["build_suite", "run_pathtraced", "SuiteError"]


class SuiteError(ValueError):
    """A suite that cannot be built or reused; the message names the key or folder."""


def _dataset(split: str, seed: int, size, n: int, sim: SimConfig, pt: PathTracedConfig, noise: bool):
    from .dataset import PathTracedDataset

    try:
        return PathTracedDataset(split=split, seed=seed, size=tuple(size), n=n, config=sim, pathtraced=pt, noise=noise)
    except MitsubaMissing as err:
        raise SuiteError(str(err)) from None


class _Names:
    """What ``export.sample_name`` reads of a dataset, from the scene plans alone (no render)."""

    def __init__(self, split: str, seed: int, size, sim: SimConfig) -> None:
        self.split, self.seed = split, seed
        self.twin = TwinRenderer(sim, tuple(size))
        self.families = self.twin.families
        self.index = SceneIndex()

    def missing(self, folder: Path, n: int) -> list[int]:
        """Samples of ``range(n)`` whose two scan folders are not both under ``folder`` yet."""
        out = []
        for i in range(n):
            family = self.twin.plan(self.seed, self.index.scene(self.split, i))[0].family
            name = sample_name(self, i, family)
            if not ((folder / f"{name}_shiny").is_dir() and (folder / f"{name}_diffuse").is_dir()):
                out.append(i)
        return out


def _manifest(part: Mapping[str, Any], split: str, seed: int, sim: SimConfig, pt: PathTracedConfig,
              noise: bool) -> dict:
    return {"split": split, "seed": seed, "size": list(part["size"]), "n": int(part["n"]), "noise": noise,
            "simulate": sim.to_dict(), "pathtraced": json.loads(json.dumps(pt.__dict__))}


def build_suite(name: str, suites: Mapping[str, Any], sim: SimConfig, pt: PathTracedConfig, noise: bool = True,
                log=print) -> list[Path]:
    """Render (or reuse) every part of suite ``name``; returns the part folders."""
    if name not in suites:
        raise SuiteError(f"suite={name}: not in pathtraced.suites (known: {sorted(suites)})")
    spec = suites[name]
    missing = {"root", "split", "seed", "parts"} - set(spec)
    if missing:
        raise SuiteError(f"pathtraced.suites.{name}: missing key(s) {sorted(missing)}")
    folders = []
    for k, part in enumerate(spec["parts"]):
        if set(part) != {"size", "n"} or len(part["size"]) != 2:
            raise SuiteError(f"pathtraced.suites.{name}.parts[{k}]: expected {{size: [H, W], n: N}}, got {dict(part)}")
        H, W = (int(v) for v in part["size"])
        folder = Path(spec["root"]) / f"{H}x{W}"
        manifest = _manifest(part, spec["split"], int(spec["seed"]), sim, pt, noise)
        path = folder / "suite.yaml"
        if path.exists():
            old = yaml.safe_load(path.read_text())
            if old != manifest:
                raise SuiteError(f"{path}: this part was rendered with other settings; move the folder away to "
                                 "render it again (a suite is never mixed)")
        else:
            folder.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(".yaml.tmp")
            tmp.write_text(yaml.safe_dump(manifest, sort_keys=True))
            os.replace(tmp, path)
        folders.append(folder)
        todo = _Names(spec["split"], int(spec["seed"]), (H, W), sim).missing(folder, int(part["n"]))
        if not todo:
            log(f"suite {name}: {folder} complete ({part['n']} scenes), kept")
            continue
        start = time.perf_counter()
        ds = _dataset(spec["split"], int(spec["seed"]), (H, W), int(part["n"]), sim, pt, noise)
        log(f"suite {name}: {len(todo)} of {part['n']} {spec['split']} scene(s) at {H}x{W} into {folder} "
            f"(Mitsuba {ds.renderer.variant}, {pt.spp} spp)")
        export_scans(ds, folder, indices=todo, log=log)
        log(f"  {H}x{W} done in {time.perf_counter() - start:.1f} s")
    return folders


def run_pathtraced(cfg: Mapping[str, Any], sim: SimConfig) -> None:
    """The ``renderer=pathtraced`` modes of ``src.generate`` (``cfg``: the plain generate config)."""
    pt = PathTracedConfig.from_dict(cfg["pathtraced"]["render"])
    noise = bool(cfg["noise"])
    if cfg.get("suite") is not None:
        if cfg.get("scans") is not None:
            raise SuiteError("suite= and scans= are separate modes; give one of them")
        build_suite(str(cfg["suite"]), cfg["pathtraced"]["suites"], sim, pt, noise)
        return
    if cfg.get("scans") is None:
        raise SuiteError("renderer=pathtraced writes scan folders: give scans=DIR (with n=, split=) or suite=NAME")
    n = int(cfg["n"])
    if n < 1:
        raise SuiteError(f"n={n}: scans=DIR needs n >= 1 scenes")
    if cfg["split"] == "all":
        raise SuiteError("split=all: path-traced scans come from one split; give split=test (or train/val)")
    if cfg.get("meshes"):
        raise SuiteError("meshes: the path-traced twin renders the procedural families only")
    start = time.perf_counter()
    ds = _dataset(cfg["split"], int(cfg["seed"]), cfg["size"], n, sim, pt, noise)
    print(f"exporting {n} path-traced {cfg['split']} scene(s) to {cfg['scans']} (Mitsuba {ds.renderer.variant}, "
          f"{pt.spp} spp)")
    export_scans(ds, cfg["scans"])
    print(f"done in {time.perf_counter() - start:.1f} s")
