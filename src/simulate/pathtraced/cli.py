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
import time
from pathlib import Path
from typing import Any, Mapping

from ..config import SimConfig
from ..export import export_scans
from ..suites import SuiteError, SuitePart
from ..suites import build_suite as build_cached_suite
from .backend import MitsubaMissing
from .config import PathTracedConfig

__all__ = ["PathTracedSuiteRenderer", "build_suite", "run_pathtraced", "SuiteError"]


def _dataset(split: str, seed: int, size, n: int, sim: SimConfig, pt: PathTracedConfig, noise: bool):
    from .dataset import PathTracedDataset

    try:
        return PathTracedDataset(split=split, seed=seed, size=tuple(size), n=n, config=sim, pathtraced=pt, noise=noise)
    except MitsubaMissing as err:
        raise SuiteError(str(err)) from None


class PathTracedSuiteRenderer:
    """``simulate.suites.SuiteRenderer`` of the path-traced twin."""

    def __init__(self, sim: SimConfig, pt: PathTracedConfig, noise: bool = True, log=print) -> None:
        self.sim, self.pt, self.noise, self.log = sim, pt, noise, log
        self.label = f"path-traced, {pt.spp} spp"

    def manifest(self, part: SuitePart) -> dict:
        if part.scenes is not None:
            raise SuiteError("pathtraced.suites: `scenes` (explicit scene ids) is a fast-twin option")
        return {"split": part.split, "seed": part.seed, "size": list(part.size), "n": part.n, "noise": self.noise,
                "simulate": self.sim.to_dict(), "pathtraced": json.loads(json.dumps(self.pt.__dict__))}

    def render(self, part: SuitePart, folder: Path, indices: list[int]) -> None:
        ds = _dataset(part.split, part.seed, part.size, part.n, self.sim, self.pt, self.noise)
        self.log(f"  Mitsuba {ds.renderer.variant}")
        export_scans(ds, folder, indices=indices, log=self.log)


def build_suite(name: str, suites: Mapping[str, Any], sim: SimConfig, pt: PathTracedConfig, noise: bool = True,
                log=print) -> list[Path]:
    """Render (or reuse) every part of ``pathtraced.suites.<name>``; returns the part folders."""
    return build_cached_suite(name, suites, PathTracedSuiteRenderer(sim, pt, noise, log), sim, "pathtraced.suites", log)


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
