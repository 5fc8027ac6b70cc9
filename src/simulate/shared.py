"""Samples that cross from DataLoader workers to the main process cheaply: built in shared memory.

A worker's tensors reach the main process through shared memory; torch copies
any storage that is not there yet into a fresh segment, and every storage costs
a file descriptor and a socket round trip in both processes. The renderer
allocates its frame buffer with :func:`frame_buffer` (shared inside a worker),
and the dataset packs the rest of a sample into one block with
:func:`share_together`. Outside workers the buffer is an ordinary tensor and the
dataset does not pack.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor
from torch.utils.data import get_worker_info

__all__ = ["frame_buffer", "share_together"]


def frame_buffer(shape: tuple[int, ...], device: torch.device, dtype: torch.dtype = torch.float32) -> Tensor:
    """The frame buffer of a render (``shape``, ``dtype``): in shared memory inside a DataLoader worker.

    A worker's sample crosses to the main process through shared memory: a buffer
    allocated there is sent as it is, where an ordinary one would be copied into a
    fresh shared segment first (some 20 MB and 5000 page faults per 256x256 sample,
    a quarter of the worker's time on a small VM).
    """
    if device.type != "cpu" or get_worker_info() is None:
        return torch.empty(shape, device=device, dtype=dtype)
    new_shared = getattr(torch.UntypedStorage, "_new_shared", None)
    if new_shared is None:  # pragma: no cover - older torch
        return torch.empty(shape, dtype=dtype).share_memory_()
    return torch.empty(0, dtype=dtype).set_(new_shared(math.prod(shape) * dtype.itemsize), 0, shape)


def share_together(tensors: dict[str, Tensor]) -> dict[str, Tensor]:
    """The CPU tensors of ``tensors`` that are not in shared memory yet, copied into one shared block.

    Each shared storage costs a DataLoader handover a file descriptor and a socket
    round trip in both processes; a sample's truth maps and labels are a dozen
    small storages, so one block instead saves a few ms per sample on a small CPU.
    Other values come back unchanged (views into one storage each).
    """
    small = {k: v for k, v in tensors.items() if isinstance(v, Tensor) and v.device.type == "cpu"
             and not v.is_shared() and v.numel() > 0}
    if not small or getattr(torch.UntypedStorage, "_new_shared", None) is None:
        return tensors
    offsets, total = {}, 0
    for key, value in small.items():
        offsets[key] = total
        total += -(-value.numel() * value.element_size() // 64) * 64  # 64-byte aligned starts
    block = torch.UntypedStorage._new_shared(total)
    out = dict(tensors)
    for key, value in small.items():
        view = torch.empty(0, dtype=value.dtype).set_(block, offsets[key] // value.element_size(), value.shape)
        out[key] = view.copy_(value)
    return out
