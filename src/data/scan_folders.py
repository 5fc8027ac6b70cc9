"""Paired scan folders as a scene source.

Layout (each twin is a scan folder of docs/scan_format.md)::

    root/
      <scene folder>/
        shiny/scan.yaml      the capture of the shiny part      (network input)
        diffuse/scan.yaml    the same view, sprayed matte        (supervision)
        scene.yaml           optional: {family: blade, scene: 12}

``scene`` groups folders that show one object (other poses or exposures) so
the split keeps them together; without it each folder is its own scene.

The simulator's export layout (``python -m src.generate``, ``src.simulate.export``)
works too: ``root/<name>_shiny/`` next to ``root/<name>_diffuse/``, with the
family the last ``_`` field of ``<name>`` (``test_0003_blade``).
Samples use the keys of docs/CONTRACTS.md (``shiny/ps4``, ``diffuse/gray``,
``truth/phase``, ...).
"""
from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import torch
import yaml

from src.data.mgaf import NPRThresholds, nonphase_regions
from src.data.views import select_keys


def capture_to_sample(capture, prefix: str) -> dict[str, torch.Tensor]:
    """A ``Capture``'s images under ``<prefix>/<name>`` with ``(C, H, W)`` shapes."""
    out = {f"{prefix}/{name}": frames.float() for name, frames in capture.phase_shift.items()}
    out[f"{prefix}/gray"] = capture.gray.float()
    for name in ("gray_inverse", "complementary", "white", "black"):
        image = getattr(capture, name)
        if image is not None:
            out[f"{prefix}/{name}"] = image.float() if image.dim() == 3 else image.float()[None]
    return out


class ScanFolderScenes:
    """Args:
        root: folder of scene folders.
        shiny, diffuse: twin sub-folder names.
        sequence: phase-shift sequence whose NPRs fill the ``npr`` key.
    """

    def __init__(self, root: str, shiny: str = "shiny", diffuse: str = "diffuse", sequence: str = "ps3") -> None:
        from src.structured_light.io import read_scan  # deferred: keeps config parsing cheap

        self._read_scan = read_scan
        self.root = Path(root)
        if not self.root.is_dir():
            raise FileNotFoundError(f"data.scenes.root={root}: no such folder of scene folders")
        self.pairs, meta = self._find_pairs(shiny, diffuse)
        self.shiny, self.diffuse, self.sequence = shiny, diffuse, sequence
        self.scene_ids = [m["scene"] for m in meta]
        names = [str(m["family"]) for m in meta]
        self.families = sorted(set(names))
        self._family_index = [self.families.index(n) for n in names]
        first = read_scan(self.pairs[0][0])
        self.rig = first.calibration
        self.period = float(first.sequences[sequence].period) if sequence in first.sequences else None
        self.bits = first.bits

    def _find_pairs(self, shiny: str, diffuse: str) -> tuple[list[tuple[Path, Path]], list[dict]]:
        """``(shiny dir, diffuse dir)`` pairs and their ``{scene, family}``, nested or suffix layout."""
        nested = sorted(p for p in self.root.iterdir() if (p / shiny / "scan.yaml").is_file())
        if nested:
            pairs = []
            for folder in nested:
                if not (folder / diffuse / "scan.yaml").is_file():
                    raise FileNotFoundError(f"{folder / diffuse / 'scan.yaml'}: the diffuse twin of {folder.name} is missing")
                pairs.append((folder / shiny, folder / diffuse))
            meta = [self._scene_meta(f) for f in nested]
            return pairs, [{"scene": m.get("scene", f.name), "family": m.get("family", "scan")} for m, f in zip(meta, nested)]
        suffixed = sorted(p for p in self.root.glob(f"*_{shiny}") if (p / "scan.yaml").is_file())
        if not suffixed:
            raise FileNotFoundError(f"data.scenes.root={self.root}: no <scene>/{shiny}/scan.yaml nor <name>_{shiny}/scan.yaml found")
        pairs, meta = [], []
        for folder in suffixed:
            name = folder.name[: -len(shiny) - 1]
            twin = folder.with_name(f"{name}_{diffuse}")
            if not (twin / "scan.yaml").is_file():
                raise FileNotFoundError(f"{twin / 'scan.yaml'}: the diffuse twin of {folder.name} is missing")
            pairs.append((folder, twin))
            meta.append({"scene": name, "family": name.rsplit("_", 1)[-1] if "_" in name else "scan"})
        return pairs, meta

    @staticmethod
    def _scene_meta(folder: Path) -> dict:
        path = folder / "scene.yaml"
        if not path.is_file():
            return {}
        meta = yaml.safe_load(path.read_text()) or {}
        if not isinstance(meta, dict) or set(meta) - {"family", "scene"}:
            raise ValueError(f"{path}: expected a mapping with optional keys family, scene; got {meta!r}")
        return meta

    def __len__(self) -> int:
        return len(self.pairs)

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        shiny = self._read_scan(self.pairs[index][0])
        diffuse = self._read_scan(self.pairs[index][1])
        if shiny.image_size != diffuse.image_size:
            raise ValueError(f"{self.pairs[index][0]}: shiny {shiny.image_size} and diffuse {diffuse.image_size} image sizes differ")
        sample = capture_to_sample(shiny, "shiny") | capture_to_sample(diffuse, "diffuse")
        if shiny.exposures:
            for name in shiny.phase_shift:
                sample[f"bracket/{name}"] = torch.stack([e.phase_shift[name].float() for e in shiny.exposures])
            sample["bracket/gray"] = torch.stack([e.gray.float() for e in shiny.exposures])
            sample["bracket/times"] = torch.tensor([e.time for e in shiny.exposures], dtype=torch.float32)
        truth = shiny.truth or diffuse.truth
        if "phase" in truth:
            sample["truth/phase"] = torch.as_tensor(truth["phase"], dtype=torch.float32)
        if "depth" in truth:
            sample["truth/depth"] = torch.as_tensor(truth["depth"], dtype=torch.float32)
        mask = torch.as_tensor(truth["mask"]).bool() if "mask" in truth else torch.ones(shiny.image_size, dtype=torch.bool)
        sample["truth/mask"] = mask
        key = f"shiny/{self.sequence}"
        if key in sample:
            sample["npr"] = nonphase_regions(sample[key], mask, NPRThresholds())
        sample["family"] = torch.tensor(self._family_index[index])
        sample["index"] = torch.tensor(index)
        return sample

    def subset(self, indices: Sequence[int], keys: Sequence[str] | None = None) -> list[dict[str, torch.Tensor]]:
        """The given scenes read once into memory (only ``keys`` when given)."""
        return [select_keys(self[i], keys) for i in indices]
