"""Deterministic train/val/test split by scene.

Samples that show the same scene (other exposures, poses, material twins) must
land in the same split, or the test set leaks into training. The split is a
pure function of the scene ids and a seed, so every rank, worker and rerun
computes the same partition without communicating.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch

SPLIT_NAMES = ("train", "val", "test")


def split_counts(n_scenes: int, fractions: Sequence[float]) -> list[int]:
    """Scenes per split by largest remainder; every split with a positive
    fraction gets at least one scene when there are enough scenes.

    >>> split_counts(10, (0.7, 0.2, 0.1))
    [7, 2, 1]
    """
    if any(f < 0 for f in fractions) or sum(fractions) <= 0:
        raise ValueError(f"split fractions must be >= 0 with a positive sum, got {list(fractions)}")
    total = float(sum(fractions))
    exact = [n_scenes * f / total for f in fractions]
    counts = [int(e) for e in exact]
    order = sorted(range(len(exact)), key=lambda i: exact[i] - counts[i], reverse=True)
    for i in order[: n_scenes - sum(counts)]:
        counts[i] += 1
    # A split asked for must not come out empty (a 20-scene test set at 10 %
    # is 2 scenes; a 5-scene one would round to 0): borrow from the largest.
    wanted = [i for i, f in enumerate(fractions) if f > 0]
    if n_scenes >= len(wanted):
        for i in wanted:
            if counts[i] == 0:
                donor = max(range(len(counts)), key=lambda j: counts[j])
                counts[donor] -= 1
                counts[i] += 1
    return counts


def split_by_scene(
    scene_ids: Sequence[int | str],
    fractions: Mapping[str, float] | Sequence[float] = (0.7, 0.2, 0.1),
    seed: int = 0,
) -> dict[str, list[int]]:
    """Partition sample indices into splits so that no scene is in two splits.

    Args:
        scene_ids: the scene of each sample, ``len == n_samples``.
        fractions: ``{"train": .7, "val": .2, "test": .1}`` or a sequence in
            ``SPLIT_NAMES`` order. Fractions count scenes, not samples.
        seed: permutation seed; the same ids and seed give the same split.

    Returns:
        ``{split name: sorted sample indices}``.
    """
    if isinstance(fractions, Mapping):
        names = list(fractions.keys())
        values = [float(fractions[k]) for k in names]
    else:
        names = list(SPLIT_NAMES[: len(fractions)])
        values = [float(f) for f in fractions]
    scenes = sorted(set(scene_ids), key=lambda s: (str(type(s)), s))
    if len(scenes) < sum(1 for v in values if v > 0):
        raise ValueError(
            f"{len(scenes)} scene(s) cannot fill {len(values)} splits {dict(zip(names, values))}: "
            "generate more scenes (data.dataset.n) or drop a split"
        )
    generator = torch.Generator().manual_seed(int(seed))
    permutation = torch.randperm(len(scenes), generator=generator).tolist()
    counts = split_counts(len(scenes), values)
    scene_split: dict[int | str, str] = {}
    start = 0
    for name, count in zip(names, counts):
        for k in permutation[start : start + count]:
            scene_split[scenes[k]] = name
        start += count
    out: dict[str, list[int]] = {name: [] for name in names}
    for index, scene in enumerate(scene_ids):
        out[scene_split[scene]].append(index)
    return out
