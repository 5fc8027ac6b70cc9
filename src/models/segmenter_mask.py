"""MGAF step 1 with a trained segmenter: predict the foreground mask M of
every training scene once and store it under ``mgaf/mask``.

The checkpoint is a ``SegmenterModule`` one (``+experiment=segmenter``); it is
read with ``weights_only=True`` and the net rebuilt from its hyperparameters,
so no Lightning state is needed.
"""
from __future__ import annotations

from collections.abc import MutableMapping, Sequence
from pathlib import Path

import torch
import torch.nn.functional as F


def load_segmenter(path: str | Path):
    """``(net, hparams)`` of a segmenter checkpoint; errors name the file and what was found."""
    from src.models.checkpoints import CheckpointError, load_checkpoint
    from src.models.restorer import build_net

    path = Path(path)
    ckpt = load_checkpoint(path)
    hp = dict(ckpt["hyper_parameters"])
    if hp.get("model_kind") != "segmenter":
        raise CheckpointError(f"{path}: hyper_parameters.model_kind is {hp.get('model_kind')!r}; "
                              "augment.transform.mask_checkpoint needs a segmenter checkpoint (+experiment=segmenter)")
    return build_net(path, hp, ckpt["state_dict"]), hp


@torch.no_grad()
def add_segmenter_masks(pool: Sequence[MutableMapping[str, torch.Tensor]], checkpoint: str | Path,
                        frames_key: str, key: str = "mgaf/mask", multiple: int = 16) -> None:
    """Predict ``(H, W)`` bool masks for every sample of ``pool`` (in place)."""
    net, hp = load_segmenter(checkpoint)
    keys = list(hp.get("input_keys") or [frames_key])
    threshold = float(hp.get("threshold", 0.5))
    for sample in pool:
        missing = [k for k in keys if k not in sample]
        if missing:
            raise KeyError(f"{checkpoint}: the segmenter reads {missing}, which the training samples lack (data.keys)")
        x = torch.cat([sample[k].float() for k in keys])[None]
        H, W = x.shape[-2:]
        pad = (0, (-W) % multiple, 0, (-H) % multiple)  # the U-Net halves the size several times
        logits = net(F.pad(x, pad, mode="reflect"))[..., :H, :W]
        sample[key] = torch.sigmoid(logits)[0, 0] > threshold
