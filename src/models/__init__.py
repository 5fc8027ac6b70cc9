"""Models: restoration / segmentation nets, their Lightning modules, and the deployment API.

Public: ``load_checkpoint`` (a verified ``weights_only`` load, :mod:`src.models.checkpoints`),
``CheckpointError``, ``weights_digest``.
"""
from .checkpoints import CheckpointError, load_checkpoint, weights_digest

__all__ = ["CheckpointError", "load_checkpoint", "weights_digest"]
