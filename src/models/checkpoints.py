"""Checkpoint files: load them safely, and know when their weights were damaged.

Every checkpoint the project writes (``RestorationModule`` / ``GANModule`` /
``SegmenterModule.on_save_checkpoint``) records ``weights_sha256``, a SHA-256 over
its ``state_dict`` (key, dtype, shape and bytes of every tensor, keys sorted).
``load_checkpoint`` recomputes it and refuses a file whose weights changed since
they were saved. A checkpoint without the entry (written by other code) loads
unverified. Exported models carry the same kind of digest: ONNX in the
``weights_sha256`` metadata entry (over the serialised graph, initializers
included), TorchScript in its ``restorer.json`` extra file (over the module's
``state_dict``); ``load_onnx`` and ``load_torchscript`` verify it.

A file that cannot be read (random bytes, truncated, a pickle with Python
objects) gets a one-line ``CheckpointError`` naming the file. The message never
suggests ``weights_only=False``: that would execute code from an untrusted file.
"""
from __future__ import annotations

import hashlib
import json
import pickle
import re
import zipfile
from collections.abc import Mapping
from pathlib import Path

import torch

DIGEST_KEY = "weights_sha256"
TORCHSCRIPT_META = "restorer.json"


class CheckpointError(ValueError):
    """A checkpoint that cannot restore this scan; the message names the file and what was expected."""


def weights_digest(state_dict: Mapping[str, object]) -> str:
    """SHA-256 hex digest of a ``state_dict``: every tensor's key, dtype, shape and bytes, keys sorted."""
    h = hashlib.sha256()
    for key in sorted(state_dict):
        value = state_dict[key]
        h.update(key.encode() + b"\0")
        if isinstance(value, torch.Tensor):
            t = value.detach().cpu().contiguous().reshape(-1)
            h.update(f"{t.dtype}{tuple(value.shape)}".encode())
            h.update(t.view(torch.uint8).numpy().tobytes() if t.numel() else b"")
        else:
            h.update(repr(value).encode())
    return h.hexdigest()


def add_weights_digest(checkpoint: dict) -> dict:
    """Record the digest of ``checkpoint['state_dict']`` in the checkpoint (an ``on_save_checkpoint`` hook)."""
    checkpoint[DIGEST_KEY] = weights_digest(checkpoint["state_dict"])
    return checkpoint


def _unreadable(path: Path, err: BaseException) -> CheckpointError:
    """A one-line error for a file torch cannot load safely, without torch's advice to lower weights_only."""
    unsupported = re.search(r"GLOBAL (\S+)", str(err)) if isinstance(err, pickle.UnpicklingError) else None
    if unsupported:
        reason = f"it holds Python objects that a safe load refuses ({unsupported.group(1)})"
    elif not zipfile.is_zipfile(path):
        reason = "not a torch checkpoint archive (damaged, or another kind of file)"
    else:
        reason = "the archive is damaged or truncated"
    return CheckpointError(f"{path}: cannot load as a checkpoint: {reason}")


def load_checkpoint(path: str | Path, verify: bool = True) -> dict:
    """Load a Lightning checkpoint with ``torch.load(weights_only=True)`` on the CPU.

    Raises ``CheckpointError`` (one line, naming the file) for a missing or
    unreadable file, a file without ``state_dict`` / ``hyper_parameters``, and
    (``verify``) weights that do not match their recorded digest.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint file not found" if not path.exists()
                              else f"{path}: not a file (expected a .ckpt checkpoint)")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # pickle, zip and torch errors have many types; all mean "not usable"
        raise _unreadable(path, err) from None
    if not isinstance(ckpt, dict) or "state_dict" not in ckpt or "hyper_parameters" not in ckpt:
        found = sorted(map(str, ckpt))[:8] if isinstance(ckpt, dict) else type(ckpt).__name__
        raise CheckpointError(f"{path}: not a Lightning checkpoint (need 'state_dict' and 'hyper_parameters', "
                              f"found {found})")
    if not isinstance(ckpt["state_dict"], Mapping):
        raise CheckpointError(f"{path}: state_dict is a {type(ckpt['state_dict']).__name__}, expected a mapping")
    recorded = ckpt.get(DIGEST_KEY)
    if verify and recorded is not None and weights_digest(ckpt["state_dict"]) != recorded:
        raise CheckpointError(f"{path}: the weights do not match the digest recorded when the checkpoint was "
                              "saved (the file is damaged or was altered); use an intact copy")
    return ckpt


# ----------------------------------------------------------------------------- exported models


def onnx_digest(model) -> str:
    """SHA-256 of an ``onnx.ModelProto``'s graph (nodes and initializers), serialised deterministically."""
    return hashlib.sha256(model.graph.SerializeToString(deterministic=True)).hexdigest()


def load_onnx(path: str | Path):
    """Load an exported ONNX model and verify its ``weights_sha256`` metadata -> ``onnx.ModelProto``."""
    import onnx

    path = Path(path)
    try:
        model = onnx.load(str(path))
    except Exception as err:
        raise CheckpointError(f"{path}: not a readable ONNX model ({type(err).__name__})") from None
    meta = {p.key: p.value for p in model.metadata_props}
    if DIGEST_KEY not in meta:
        raise CheckpointError(f"{path}: no {DIGEST_KEY} metadata; not a model exported by python -m src.export")
    if onnx_digest(model) != meta[DIGEST_KEY]:
        raise CheckpointError(f"{path}: the graph does not match the digest recorded at export (the file is "
                              "damaged or was altered); export it again")
    return model


def load_torchscript(path: str | Path, map_location: str = "cpu") -> tuple[torch.jit.ScriptModule, dict]:
    """Load an exported TorchScript model and verify the digest in its ``restorer.json`` -> (module, metadata)."""
    path = Path(path)
    extra = {TORCHSCRIPT_META: ""}
    try:
        module = torch.jit.load(str(path), map_location=map_location, _extra_files=extra)
        meta = json.loads(extra[TORCHSCRIPT_META] or "{}")
    except Exception as err:
        raise CheckpointError(f"{path}: not a readable TorchScript model ({type(err).__name__})") from None
    if DIGEST_KEY not in meta:
        raise CheckpointError(f"{path}: no {DIGEST_KEY} in {TORCHSCRIPT_META}; not a model exported by "
                              "python -m src.export")
    if weights_digest(module.state_dict()) != meta[DIGEST_KEY]:
        raise CheckpointError(f"{path}: the weights do not match the digest recorded at export (the file is "
                              "damaged or was altered); export it again")
    return module, meta
