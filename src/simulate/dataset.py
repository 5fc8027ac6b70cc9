"""On-the-fly training data: ``SyntheticFringeDataset(split, seed, size, n)``.

Sample ``i`` of a split is rendered when asked for, deterministically from
``(seed, split, i)`` (see ``seeding.py``), on the CPU or a GPU; the same
sample is the same bytes on the CPU in every run and process. Keys and
shapes are those of docs/CONTRACTS.md (single samples, no batch dimension):

- ``shiny/<seq>``, ``diffuse/<seq>`` for ``ps3 (3, H, W)``, ``ps4``, ``ps12``,
  ``gray (5, H, W)``, ``gray_inverse``, ``complementary (1, H, W)``,
  ``white (1, H, W)``, ``black (1, H, W)``: float32 in [0, 1], 8-bit levels
  (``frames_dtype=torch.uint8``: the levels 0..255 themselves);
- ``bracket/ps4 (E, 4, H, W)``, ``bracket/gray (E, 5, H, W)``, ``bracket/times (E,)``;
- ``truth/phase``, ``truth/depth`` (float32, NaN where undefined),
  ``truth/mask`` (bool), ``truth/ids`` (long), ``npr`` (bool), ``family``, ``index``.

``render_batch(indices)`` renders several samples at once (batched tensors,
what a GPU wants).
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import torch
from torch.utils.data import Dataset, get_worker_info

from src.utils.numbers import is_int

from .config import SimConfig
from .render import TwinRenderer
from .seeding import SceneIndex, SplitError
from .shared import share_together

__all__ = ["SyntheticFringeDataset"]


class SyntheticFringeDataset(Dataset):
    """Paired shiny / matte-coated fringe captures of procedural (or user-mesh) scenes.

    Args:
        split: ``"train"``, ``"val"``, ``"test"`` (70/20/10 by scene index) or ``"all"``.
        seed: dataset seed; with ``split`` and ``i`` it fixes sample ``i`` entirely.
        size: ``(H, W)`` of the camera images (camera intrinsics scaled, see ``rig.py``).
        n: number of samples.
        config: a :class:`SimConfig` or a nested mapping of its fields (None: defaults).
        device: where to render (``"cpu"``, ``"cuda"``); CPU results are bit-exact.
        meshes: user mesh files; scenes then show one of them (``scene.mesh_fraction``).
        mesh_pose: ``"random"`` or ``"as_is"`` (see ``mesh.py``).
        splits: split fractions (multiples of 0.01), default 70/20/10.
        noise: sensor noise on (off gives noise-free 8-bit captures).
        keys: render only these capture keys (truth always included); None: all.
            The keys rendered are the same bytes as in a full render.
        frames_dtype: ``torch.float32`` (default, level / 255) or ``torch.uint8`` (the level:
            a quarter of the bytes, so DataLoader workers hand samples over about twice as
            fast on a small CPU; convert with ``frames.float() / 255`` where the batch lands,
            e.g. on the GPU).

        scenes: explicit global scene ids, ``len == n`` (sample ``i`` is scene ``scenes[i]``, named
            after ``split``), e.g. a data module's test split of ``SyntheticScenes``; None: the
            split's scenes of the scene index.
    """

    def __init__(self, split: str = "train", seed: int = 0, size: Sequence[int] = (256, 256), n: int = 1000,
                 config: SimConfig | Mapping[str, Any] | None = None, device: str | torch.device = "cpu",
                 meshes: Sequence[str] | None = None, mesh_pose: str = "random",
                 splits: Mapping[str, float] | None = None, noise: bool = True,
                 keys: Sequence[str] | None = None, frames_dtype: torch.dtype = torch.float32,
                 scenes: Sequence[int] | None = None) -> None:
        self.config = config if isinstance(config, SimConfig) else SimConfig.from_dict(config)
        self.index = SceneIndex(splits)
        self.index.check(split)
        if not is_int(n) or n < 1:
            raise SplitError(f"n: a dataset needs at least one sample, got n={n!r} for split {split!r}")
        if len(size) != 2 or any(int(s) < 8 for s in size):
            raise ValueError(f"size: expected (H, W) with both >= 8 pixels, got {tuple(size)}")
        self.split, self.seed, self.n, self.noise = split, int(seed), n, noise
        self._explicit = None if scenes is None else [int(v) for v in scenes]
        if self._explicit is not None and (len(self._explicit) != n or min(self._explicit, default=0) < 0):
            raise SplitError(f"scenes: expected {n} scene ids >= 0 (one per sample), got {len(self._explicit)}")
        self.keys = None if keys is None else list(keys)
        if frames_dtype not in (torch.float32, torch.uint8):
            raise ValueError(f"frames_dtype: expected torch.float32 or torch.uint8, got {frames_dtype!r}")
        self.frames_dtype = frames_dtype
        self.size = (int(size[0]), int(size[1]))
        library = None
        if meshes:
            from .mesh import MeshLibrary

            sc = self.config.scene
            library = MeshLibrary(meshes, pose=mesh_pose, volume=(sc.volume_near, sc.volume_far),
                                  max_height=sc.object_height[1])
        self.renderer = TwinRenderer(self.config, self.size, device, library)

    # ----------------------------------------------------------------------------- metadata
    @property
    def rig(self):
        """The bench as ``src.structured_light.geometry.Rig`` at the image size."""
        return self.renderer.rig

    @property
    def period(self) -> float:
        """Projector pixels per fringe period of every phase-shift sequence."""
        return float(self.config.sequence.period)

    @property
    def bits(self) -> int:
        """Gray-code bits (without the complementary bit)."""
        return int(self.config.sequence.bits)

    @property
    def families(self) -> tuple[str, ...]:
        """Object family names; ``family`` indexes this (``len(families)`` = user mesh)."""
        return self.renderer.families

    @property
    def sequence_steps(self) -> dict[str, int]:
        """``{"ps3": 3, ...}``: the phase-shift sequences rendered."""
        return {f"ps{n}": int(n) for n in self.config.sequence.steps}

    @property
    def scene_ids(self) -> list[int]:
        """Global scene index of every sample (each sample is its own scene)."""
        return [self._scene(i) for i in range(self.n)]

    # ----------------------------------------------------------------------------- access
    def __len__(self) -> int:
        return self.n

    def _scene(self, i: int) -> int:
        if isinstance(i, torch.Tensor):
            i = int(i)
        if i < 0:
            i += self.n
        if not 0 <= i < self.n:
            raise IndexError(f"sample {i} out of range for a dataset of {self.n} ({self.split!r} split)")
        return self._explicit[i] if self._explicit is not None else self.index.scene(self.split, i)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        batch = self.renderer.render(self.seed, [self._scene(i)], noise=self.noise, keys=self.keys,
                                     frames_dtype=self.frames_dtype)
        sample = {k: v[0] for k, v in batch.items()}
        # In a DataLoader worker the frames are rendered into shared memory; the rest goes into one block.
        return share_together(sample) if get_worker_info() is not None else sample

    def render_batch(self, indices: Sequence[int], bracket_full: bool = False) -> dict[str, torch.Tensor]:
        """Samples ``indices`` as one batch (leading dimension ``B``)."""
        return self.renderer.render(self.seed, [self._scene(i) for i in indices], noise=self.noise,
                                    bracket_full=bracket_full, keys=None if bracket_full else self.keys,
                                    frames_dtype=self.frames_dtype)

    def subset(self, indices: Sequence[int]) -> "DatasetView":
        """A lazy view of some samples (renders on access, keeps the metadata)."""
        return DatasetView(self, list(indices))


class DatasetView(Dataset):
    """Samples ``indices`` of a :class:`SyntheticFringeDataset`, rendered on access."""

    def __init__(self, base: SyntheticFringeDataset, indices: list[int]) -> None:
        self.base, self.indices = base, indices

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        return self.base[self.indices[i]]

    def __getattr__(self, name: str):
        if name in ("rig", "period", "bits", "families", "sequence_steps", "config", "size", "seed", "split"):
            return getattr(self.base, name)
        raise AttributeError(name)

    @property
    def scene_ids(self) -> list[int]:
        return [self.base._scene(i) for i in self.indices]
