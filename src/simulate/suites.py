"""Cached test suites of scan folders: every part of a suite under ``<root>/<H>x<W>/``.

A suite is a mapping ``{root, split, seed, parts: [{size: [H, W], n: N}, ...]}`` (conf/generate.yaml
``suites:``, conf/pathtraced/default.yaml ``suites:``), optionally with ``scenes``: the global scene
ids of the samples (e.g. a data module's test split; each part takes the first ``n``). ``build_suite`` writes each part's scan
folders through a renderer's ``render(part, folder, indices)`` and records what the part was
rendered with in ``<part>/suite.yaml`` (the renderer's ``manifest(part)``). Scan folders already
there are complete (atomic writes) and are kept, so a second run costs nothing and an interrupted
one resumes; a part rendered with other settings is refused rather than mixed.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Protocol

import yaml

from .config import SimConfig
from .export import sample_name
from .render import TwinRenderer
from .seeding import SceneIndex

__all__ = ["SuiteError", "SuitePart", "SuiteRenderer", "TwinSuiteRenderer", "build_suite", "missing_samples",
           "suite_parts"]


class SuiteError(ValueError):
    """A suite that cannot be built or reused; the message names the key or folder."""


@dataclass(frozen=True)
class SuitePart:
    """One part of a suite: ``n`` scenes of ``split`` (scene seed ``seed``) at ``size = (H, W)`` pixels;
    ``scenes``: their global scene ids when given (else the split's scenes of the scene index)."""

    split: str
    seed: int
    size: tuple[int, int]
    n: int
    scenes: tuple[int, ...] | None = None

    def scene(self, i: int, index: SceneIndex) -> int:
        """The global scene id of sample ``i``."""
        return self.scenes[i] if self.scenes is not None else index.scene(self.split, i)

    @property
    def name(self) -> str:
        """The part's folder name, ``<H>x<W>``."""
        return f"{self.size[0]}x{self.size[1]}"


class SuiteRenderer(Protocol):
    """What ``build_suite`` needs of a renderer."""

    label: str  # e.g. "fast twin", "Mitsuba scalar_rgb, 16 spp": printed with the progress

    def manifest(self, part: SuitePart) -> dict:
        """Everything the part's scenes depend on (written to and compared with ``suite.yaml``)."""

    def render(self, part: SuitePart, folder: Path, indices: list[int]) -> None:
        """Write samples ``indices`` of the part as scan folder pairs under ``folder``."""


class TwinSuiteRenderer:
    """``SuiteRenderer`` of the fast twin (the training renderer), on ``device``."""

    label = "fast twin"

    def __init__(self, sim: SimConfig, noise: bool = True, device: str = "cpu", log: Callable[[str], None] = print):
        self.sim, self.noise, self.device, self.log = sim, noise, device, log

    def manifest(self, part: SuitePart) -> dict:
        explicit = {} if part.scenes is None else {"scenes": list(part.scenes)}
        return {"renderer": "fast", "split": part.split, "seed": part.seed, "size": list(part.size), "n": part.n,
                "noise": self.noise, "simulate": self.sim.to_dict(), **explicit}

    def render(self, part: SuitePart, folder: Path, indices: list[int]) -> None:
        from .dataset import SyntheticFringeDataset
        from .export import export_scans

        ds = SyntheticFringeDataset(split=part.split, seed=part.seed, size=part.size, n=part.n, config=self.sim,
                                    device=self.device, noise=self.noise, scenes=part.scenes)
        export_scans(ds, folder, indices=indices, log=self.log)


def suite_parts(name: str, suites: Mapping[str, Any], key: str) -> tuple[Path, list[SuitePart]]:
    """``(root, parts)`` of suite ``name`` in ``suites`` (the config mapping found at ``key``), checked."""
    if name not in suites:
        raise SuiteError(f"suite={name}: not in {key} (known: {sorted(suites)})")
    spec = suites[name]
    missing = {"root", "split", "seed", "parts"} - set(spec)
    if missing:
        raise SuiteError(f"{key}.{name}: missing key(s) {sorted(missing)}")
    parts = []
    for k, part in enumerate(spec["parts"]):
        if set(part) != {"size", "n"} or len(part["size"]) != 2:
            raise SuiteError(f"{key}.{name}.parts[{k}]: expected {{size: [H, W], n: N}}, got {dict(part)}")
        size = tuple(int(v) for v in part["size"])
        if min(size) < 8 or int(part["n"]) < 1:
            raise SuiteError(f"{key}.{name}.parts[{k}]: expected size >= 8 pixels and n >= 1, got {dict(part)}")
        scenes = spec.get("scenes")
        if scenes is not None and len(scenes) < int(part["n"]):
            raise SuiteError(f"{key}.{name}.parts[{k}]: n={part['n']} but {key}.{name}.scenes lists {len(scenes)}")
        parts.append(SuitePart(str(spec["split"]), int(spec["seed"]), size, int(part["n"]),
                               None if scenes is None else tuple(int(v) for v in scenes[: int(part["n"])])))
    return Path(str(spec["root"])), parts


class _Names:
    """What ``export.sample_name`` reads of a dataset, from the scene plans alone (no render)."""

    def __init__(self, split: str, seed: int, size, sim: SimConfig) -> None:
        self.split, self.seed = split, seed
        self.twin = TwinRenderer(sim, tuple(size))
        self.families = self.twin.families
        self.index = SceneIndex()


def missing_samples(part: SuitePart, folder: Path, sim: SimConfig) -> list[int]:
    """Samples of ``range(part.n)`` whose two scan folders are not both under ``folder`` yet.

    Both twins name a sample after its scene plan (same seed, split and index: same family), so
    this holds for the fast and the path-traced renderer alike.
    """
    names = _Names(part.split, part.seed, part.size, sim)
    out = []
    for i in range(part.n):
        family = names.twin.plan(part.seed, part.scene(i, names.index))[0].family
        name = sample_name(names, i, family)
        if not ((folder / f"{name}_shiny").is_dir() and (folder / f"{name}_diffuse").is_dir()):
            out.append(i)
    return out


def _check_manifest(folder: Path, manifest: dict) -> None:
    path = folder / "suite.yaml"
    if path.exists():
        if yaml.safe_load(path.read_text()) != manifest:
            raise SuiteError(f"{path}: this part was rendered with other settings; move the folder away to "
                             "render it again (a suite is never mixed)")
        return
    folder.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".yaml.tmp-{os.getpid()}")
    tmp.write_text(yaml.safe_dump(manifest, sort_keys=True))
    os.replace(tmp, path)


def build_suite(name: str, suites: Mapping[str, Any], renderer: SuiteRenderer, sim: SimConfig, key: str,
                log: Callable[[str], None] = print) -> list[Path]:
    """Render (or reuse) every part of suite ``name`` of ``suites`` (config key ``key``) with
    ``renderer``; returns the part folders ``<root>/<H>x<W>``."""
    root, parts = suite_parts(name, suites, key)
    folders = []
    for part in parts:
        folder = root / part.name
        _check_manifest(folder, renderer.manifest(part))
        folders.append(folder)
        todo = missing_samples(part, folder, sim)
        if not todo:
            log(f"suite {name}: {folder} complete ({part.n} scenes), kept")
            continue
        start = time.perf_counter()
        log(f"suite {name}: {len(todo)} of {part.n} {part.split} scene(s) at {part.name} into {folder} "
            f"({renderer.label})")
        renderer.render(part, folder, todo)
        log(f"  {part.name} done in {time.perf_counter() - start:.1f} s")
    return folders
