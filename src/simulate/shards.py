"""Pre-rendered twin samples on disk: resumable, atomic shards with a checksummed manifest.

Layout under ``root``::

    manifest.json              # dataset settings + every finished shard and its sha256
    <split>/shard_00000.pt     # torch.save of stacked samples (frames as uint8, exact)

A shard is rendered, written to a temporary file in the same folder, flushed
to disk and renamed into place; only then is it entered in the manifest
(also replaced atomically). A generation killed at any point leaves at most a
temporary file (removed on the next run) and possibly a finished shard the
manifest does not list yet (verified by loading, then entered). A rerun
skips every shard whose file matches its manifest checksum and renders the
rest. A ``root`` holding a different dataset (other seed, size, settings or
shard size) is refused, never overwritten.

:class:`ShardDataset` reads the shards back (float32 frames in [0, 1]).
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from pathlib import Path
from typing import Callable, Iterable

import torch
from torch.utils.data import Dataset

from .dataset import SyntheticFringeDataset

__all__ = ["ShardDataset", "ShardError", "write_shards"]

MANIFEST = "manifest.json"
FORMAT = 1


class ShardError(ValueError):
    """A shard folder that is corrupt or holds another dataset; the message names the file."""


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _atomic_save(path: Path, write: Callable[[Path], None]) -> None:
    """Write via a temporary sibling, fsync, rename: the path is either absent or complete."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        write(Path(tmp))
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _pack(batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Frames -> uint8 (they are k/255 exactly), the rest as is, all on the CPU."""
    out = {}
    for key, value in batch.items():
        value = value.cpu()
        if value.is_floating_point() and not key.startswith("truth/") and key != "bracket/times":
            value = torch.round(value * 255.0).to(torch.uint8)
        out[key] = value
    return out


def _settings(dataset: SyntheticFringeDataset, shard_size: int) -> dict:
    settings = {"format": FORMAT, "seed": dataset.seed, "size": list(dataset.size), "shard_size": shard_size,
                "noise": dataset.noise, "splits": dataset.index.fractions, "simulator": dataset.config.to_dict(),
                "meshes": [str(p) for p in dataset.renderer.meshes.paths] if dataset.renderer.meshes else [],
                # noisy bytes depend on the generator (compiled CPU stage, torch CPU, CUDA): never mix two in one dataset
                "noise_stream": dataset.renderer.noise_stream if dataset.noise else None}
    return json.loads(json.dumps(settings))  # as it reads back from the manifest


def _read_manifest(root: Path) -> dict | None:
    path = root / MANIFEST
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ShardError(f"{path}: corrupt manifest ({err}); move the folder away and regenerate") from None


def _write_manifest(root: Path, manifest: dict) -> None:
    _atomic_save(root / MANIFEST, lambda p: p.write_text(json.dumps(manifest, indent=1, sort_keys=True)))


def write_shards(root: str | Path, datasets: Iterable[SyntheticFringeDataset], shard_size: int = 32,
                 render_batch: int = 4, log: Callable[[str], None] = print) -> dict:
    """Render every sample of ``datasets`` (one per split, same settings) into shards under ``root``.

    Returns the manifest. Finished shards are kept (see module docstring).
    """
    root = Path(root)
    datasets = list(datasets)
    if shard_size < 1:
        raise ShardError(f"shard_size: expected >= 1, got {shard_size}")
    settings = _settings(datasets[0], shard_size)
    manifest = _read_manifest(root)
    if manifest is None:
        if root.exists() and any(root.iterdir()):
            raise ShardError(f"{root}: folder exists and has no {MANIFEST}; refusing to write shards into it "
                             "(choose another out= or empty it)")
        manifest = {"settings": settings, "shards": {}}
    elif manifest.get("settings") != settings:
        raise ShardError(
            f"{root / MANIFEST}: the folder holds another dataset (different seed, size, shard size, simulator "
            f"settings or noise stream: it has {manifest.get('settings', {}).get('noise_stream')!r}, this run draws "
            f"{settings['noise_stream']!r}); choose another out= (outputs are never overwritten)")
    for tmp in root.glob("*/.shard_*.tmp"):
        tmp.unlink()  # left by a killed run
    for dataset in datasets:
        split = dataset.split
        entries = {e["file"]: e for e in manifest["shards"].get(split, [])}
        count = (len(dataset) + shard_size - 1) // shard_size
        done = skipped = 0
        for k in range(count):
            start, stop = k * shard_size, min(len(dataset), (k + 1) * shard_size)
            rel = f"{split}/shard_{k:05d}.pt"
            path = root / rel
            entry = entries.get(rel)
            if entry and path.is_file() and entry["count"] == stop - start and _sha256(path) == entry["sha256"]:
                skipped += 1
                continue
            if entry is None and path.is_file() and _complete(path, stop - start):
                pass  # renamed into place before the manifest was updated: keep it
            else:
                parts = [_pack(dataset.render_batch(range(a, min(stop, a + render_batch))))
                         for a in range(start, stop, render_batch)]
                data = {key: torch.cat([p[key] for p in parts]) for key in parts[0]}
                data["scene"] = torch.tensor(dataset.scene_ids[start:stop])
                _atomic_save(path, lambda p, d=data: torch.save(d, p))
                done += 1
            entries[rel] = {"file": rel, "start": start, "count": stop - start, "sha256": _sha256(path)}
            manifest["shards"][split] = sorted(entries.values(), key=lambda e: e["start"])
            manifest.setdefault("samples", {})[split] = max(manifest.get("samples", {}).get(split, 0), stop)
            _write_manifest(root, manifest)
        log(f"  {split}: {count} shard(s), {done} rendered, {skipped} already complete")
    return manifest


def _complete(path: Path, count: int) -> bool:
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception:  # a torn or foreign file: render it again
        return False
    return isinstance(data, dict) and "scene" in data and len(data["scene"]) == count


class ShardDataset(Dataset):
    """Samples of one split read back from ``write_shards`` output (CONTRACTS keys, float32 frames).

    Args:
        root: the shard folder; split: which split; verify: check each shard's sha256 on first load.
    """

    def __init__(self, root: str | Path, split: str = "train", verify: bool = True) -> None:
        self.root = Path(root)
        manifest = _read_manifest(self.root)
        if manifest is None:
            raise ShardError(f"{self.root}: no {MANIFEST}; generate with python -m src.generate out={self.root}")
        shards = manifest["shards"].get(split, [])
        if not shards:
            raise ShardError(f"{self.root / MANIFEST}: split {split!r} has no shards; present: "
                             f"{sorted(manifest['shards'])}")
        self.entries, self.verify = shards, verify
        self.settings = manifest["settings"]
        self._cache: tuple[int, dict] | None = None

    def __len__(self) -> int:
        return sum(e["count"] for e in self.entries)

    def _shard(self, k: int) -> dict:
        if self._cache is not None and self._cache[0] == k:
            return self._cache[1]
        entry = self.entries[k]
        path = self.root / entry["file"]
        if not path.is_file():
            raise ShardError(f"{path}: shard listed in the manifest is missing")
        if self.verify and _sha256(path) != entry["sha256"]:
            raise ShardError(f"{path}: checksum mismatch (corrupt or replaced shard); regenerate it")
        data = torch.load(path, map_location="cpu", weights_only=True)
        self._cache = (k, data)
        return data

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        if i < 0:
            i += len(self)
        for k, entry in enumerate(self.entries):
            if entry["start"] <= i < entry["start"] + entry["count"]:
                data = self._shard(k)
                j = i - entry["start"]
                return {key: (v[j].float() / 255.0 if v.dtype == torch.uint8 else v[j]) for key, v in data.items()}
        raise IndexError(f"sample {i} out of range ({len(self)} samples)")
