"""The digital twin (``src.simulate``'s ``TwinRenderer``) as a scene source.

Scenes are rendered once, up front, into memory (the renderer is fast and a
training step must not wait for it), optionally persisted as shards under
``data/cache/<fingerprint>/`` so sweeps and reruns with the same data
settings load instead of render (``cache=disk``), or rendered per access
(``cache=none``, for data sets larger than memory). Only the keys a split
needs are kept.
"""
from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import torch

from src.data.views import select_keys

log = logging.getLogger(__name__)

CACHE_MODES = ("memory", "disk", "none")


class LazySubset(Sequence):
    """Scenes rendered on access (``cache=none``)."""

    def __init__(self, source: "SyntheticScenes", indices: Sequence[int], keys: Sequence[str] | None) -> None:
        self.source, self.indices, self.keys = source, list(indices), keys

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, i):  # type: ignore[override]
        return self.source._render([self.indices[i]], self.keys)[0]


class SyntheticScenes:
    """Args:
        n: number of scenes (all splits together; the DataModule splits them).
        size: ``[H, W]`` of the rendered images.
        seed: data set seed (scene ``i`` is a pure function of ``seed`` and ``i``).
        cache: ``memory``, ``disk`` or ``none`` (module docstring).
        cache_dir: where ``disk`` shards go.
        simulator: ``SimConfig`` settings (nested mapping, validated by the simulator).
        render_batch: scenes rendered per batched renderer call.
        noise: sensor noise on (the realistic default).
    """

    def __init__(self, n: int, size: Sequence[int] = (128, 128), seed: int = 0, cache: str = "memory",
                 cache_dir: str | None = None, simulator: Mapping[str, Any] | None = None,
                 render_batch: int = 16, noise: bool = True) -> None:
        from src.simulate.config import SimConfig
        from src.simulate.render import TwinRenderer

        if cache not in CACHE_MODES:
            raise ValueError(f"data.scenes.cache={cache!r}: expected one of {CACHE_MODES}")
        if cache == "disk" and not cache_dir:
            raise ValueError("data.scenes.cache=disk needs data.scenes.cache_dir")
        self.n, self.size, self.seed, self.cache = int(n), tuple(int(s) for s in size), int(seed), cache
        self.cache_dir = Path(cache_dir) if cache_dir else None
        self.simulator = dict(simulator or {})
        self.render_batch, self.noise = int(render_batch), bool(noise)
        config = SimConfig.from_dict(self.simulator)
        self.renderer = TwinRenderer(config, size=self.size)
        self.scene_ids = list(range(self.n))
        self.rig = self.renderer.rig
        self.period = float(config.sequence.period)
        self.bits = int(config.sequence.bits)
        self.families = list(self.renderer.families)

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        return self._render([index], None)[0]

    def fingerprint(self, keys: Sequence[str] | None) -> str:
        spec = {"n": self.n, "size": self.size, "seed": self.seed, "simulator": self.simulator,
                "keys": sorted(keys) if keys is not None else None,
                # the code that renders the bytes: a cache written by another stream is not these scenes
                "stream": self.renderer.noise_stream if self.noise else None}
        return hashlib.blake2b(json.dumps(spec, sort_keys=True, default=str).encode(), digest_size=8).hexdigest()

    def _render(self, indices: Sequence[int], keys: Sequence[str] | None) -> list[dict[str, torch.Tensor]]:
        """Render in batches (one renderer call per ``render_batch`` scenes) and unbatch."""
        out: list[dict[str, torch.Tensor]] = []
        for start in range(0, len(indices), self.render_batch):
            chunk = [int(i) for i in indices[start : start + self.render_batch]]
            if any(not 0 <= i < self.n for i in chunk):
                raise IndexError(f"scene index out of range 0..{self.n - 1}: {chunk}")
            # only the captures `keys` asks for are rendered (the same bytes as in a full render)
            batch = self.renderer.render(self.seed, chunk, noise=self.noise, keys=keys)
            batch["index"] = torch.tensor(chunk)
            for b in range(len(chunk)):
                # clone: a view would keep the whole batch tensor alive
                out.append(select_keys({k: v[b].clone() for k, v in batch.items()}, keys))
        return out

    def subset(self, indices: Sequence[int], keys: Sequence[str] | None = None) -> Sequence[dict[str, torch.Tensor]]:
        """The scenes ``indices`` with only ``keys`` (None = all), cached per ``cache``."""
        if self.cache == "none":
            return LazySubset(self, indices, keys)
        if self.cache == "memory":
            return self._render(indices, keys)
        folder = self.cache_dir / self.fingerprint(keys)
        out, missing = {}, []
        for i in indices:
            path = folder / f"scene_{i:06d}.pt"
            if path.is_file():
                out[i] = torch.load(path, map_location="cpu", weights_only=True)
            else:
                missing.append(i)
        if missing:
            from src.utils.atomic import atomic_write

            log.info("rendering %d scenes into %s", len(missing), folder)
            for i, sample in zip(missing, self._render(missing, keys)):
                path = folder / f"scene_{i:06d}.pt"
                if not path.exists():  # a parallel job may have written it meanwhile
                    try:
                        atomic_write(path, lambda p, s=sample: torch.save(s, p))
                    except FileExistsError:
                        pass
                out[i] = sample
        return [out[i] for i in indices]
