"""Helpers shared by the Lightning modules: plain configs, net building, sequences, checkpoint hyperparameters."""

from __future__ import annotations

import copy
import inspect
import re
from collections.abc import Mapping
from typing import Any

import hydra.utils
import torch
from omegaconf import DictConfig, OmegaConf
from torch import nn

MODEL_KINDS = ("restoration", "segmenter", "gan")
PHASE_INPUTS = ("train_only", "always", "never")


def plain(config: Any, name: str) -> dict | None:
    """A config as a plain ``dict`` (resolved, deep-copied) so it pickles under ``weights_only=True``."""
    if config is None:
        return None
    if isinstance(config, DictConfig):
        return OmegaConf.to_container(config, resolve=True)  # type: ignore[return-value]
    if isinstance(config, Mapping):
        return copy.deepcopy(dict(config))
    raise TypeError(f"{name}: expected a config mapping with _target_ (dict / DictConfig), got {type(config).__name__}")


def build(config: Mapping, name: str) -> Any:
    """Instantiate a ``{_target_: ..., **kwargs}`` config, naming ``name`` in the error if it has no target."""
    if "_target_" not in config:
        raise ValueError(f"{name}: config needs a _target_ (e.g. src.models.components.mafusionnet.MAFusionNet), got keys {sorted(config)}")
    return hydra.utils.instantiate(config, _convert_="all")


def build_loss(config: Mapping | None, default: type) -> nn.Module:
    """A loss from its config: ``_target_`` honoured, else ``default(**config)``."""
    config = dict(config or {})
    if "_target_" in config:
        return build(config, "loss")
    return default(**config)


def sequence_steps(sequence: str) -> int:
    """``"ps3" -> 3``: frames of a phase-shift sequence named ``ps<N>``."""
    match = re.fullmatch(r"ps(\d+)", str(sequence))
    if not match or int(match.group(1)) < 3:
        raise ValueError(f"sequence: expected 'ps<N>' with N >= 3 (e.g. 'ps3', 'ps4', 'ps12'), got {sequence!r}")
    return int(match.group(1))


def resolve_frames(frames: int | str, steps: int) -> int:
    """``frames``: 1 (one frame per forward, the paper) or N / ``"N"`` / steps (the whole stack)."""
    if frames in ("N", "n", "all", steps):
        return steps
    if frames == 1:
        return 1
    raise ValueError(f"frames: expected 1 or N (= {steps} for this sequence), got {frames!r}")


def net_config(net: Any, channels: int, phase_input: str) -> dict:
    """The net config with ``channels`` (and ``phase_input`` where the net takes one) checked or filled in."""
    config = plain(net, "net")
    if config is None:
        raise ValueError("net: a net config with _target_ is required")
    if config.setdefault("channels", channels) != channels:
        raise ValueError(f"net.channels={config['channels']} but the module restores {channels} frame(s) per call (frames/sequence)")
    if "phase_input" in config:
        if config["phase_input"] != phase_input:
            raise ValueError(f"net.phase_input={config['phase_input']!r} but the module's phase_input={phase_input!r}")
    elif _takes(config, "phase_input"):
        config["phase_input"] = phase_input
    elif phase_input != "never":
        raise ValueError(f"net {config.get('_target_')} takes no phase input: set phase_input: never (got {phase_input!r})")
    return config


def _takes(config: Mapping, argument: str) -> bool:
    """Whether the ``_target_`` class of ``config`` has a constructor argument named ``argument``."""
    try:
        target = hydra.utils.get_class(config["_target_"])
    except Exception:  # unknown target: build() reports it with the config's name
        return False
    return argument in inspect.signature(target.__init__).parameters


def build_net(config: Mapping, phase_input: str) -> nn.Module:
    net = build(config, "net")
    found = getattr(net, "phase_input", "never")
    if found != phase_input:
        raise ValueError(f"net {config['_target_']} has phase_input={found!r}, the module {phase_input!r}")
    return net


def frames_to_net(frames: torch.Tensor, per_call: int) -> torch.Tensor:
    """``(B, N, H, W) -> (B * N / per_call, per_call, H, W)``: frame-at-a-time nets see each frame as a sample."""
    batch, steps, height, width = frames.shape
    if steps % per_call:
        raise ValueError(f"frames: {steps} frames cannot be split into groups of {per_call}")
    return frames.reshape(batch * steps // per_call, per_call, height, width)


def frames_from_net(out: torch.Tensor, batch: int) -> torch.Tensor:
    """Inverse of ``frames_to_net``: ``(B * N / c, c, H, W) -> (B, N, H, W)``."""
    return out.reshape(batch, -1, *out.shape[-2:])


def checkpoint_hparams(kind: str, net: dict, sequence: str, steps: int, frames: int, bit_depth: int, phase_input: str, crop_size: int | None, **extra: Any) -> dict:
    """The contract's hyperparameters (docs/CONTRACTS.md, Checkpoints), plain containers only."""
    if kind not in MODEL_KINDS:
        raise ValueError(f"model_kind must be one of {MODEL_KINDS}, got {kind!r}")
    if phase_input not in PHASE_INPUTS:
        raise ValueError(f"phase_input must be one of {PHASE_INPUTS}, got {phase_input!r}")
    return {
        "model_kind": kind,
        "net": net,
        "sequence": sequence,
        "steps": int(steps),
        "frames": int(frames),
        "bit_depth": int(bit_depth),
        "phase_input": phase_input,
        "crop_size": None if crop_size is None else int(crop_size),
        **extra,
    }


def _call_config(config: Any, name: str, *args: Any) -> Any:
    """Build from a ``{_target_, _partial_?, ...}`` config or call a ready partial/callable with ``args``."""
    if callable(config) and not isinstance(config, Mapping):
        return config(*args)
    config = plain(config, name)
    config.pop("_partial_", None)
    return hydra.utils.instantiate(config, _partial_=True)(*args)


def configure_optimizers(module, optimizer: Any, scheduler: Any, parameters=None):
    """Adam(lr=1e-4, fused) (paper 4.2) unless ``optimizer`` (a partial config or callable) is given; optional scheduler.

    A scheduler config may carry Lightning's ``interval`` and ``monitor`` keys.
    """
    parameters = list(module.parameters() if parameters is None else parameters)
    opt = torch.optim.Adam(parameters, lr=1e-4, fused=True) if optimizer is None else _call_config(optimizer, "optimizer", parameters)
    if scheduler is None:
        return opt
    interval, monitor = "epoch", None
    if isinstance(scheduler, Mapping):
        scheduler = plain(scheduler, "scheduler")
        interval = scheduler.pop("interval", "epoch")
        monitor = scheduler.pop("monitor", None)
    lr_scheduler = {"scheduler": _call_config(scheduler, "scheduler", opt), "interval": interval}
    if monitor:
        lr_scheduler["monitor"] = monitor
    return {"optimizer": opt, "lr_scheduler": lr_scheduler}


def datamodule_attr(module, name: str) -> Any:
    """``trainer.datamodule.<name>`` or ``trainer.datamodule.scenes.<name>`` if present, else None."""
    trainer = getattr(module, "_trainer", None)
    datamodule = getattr(trainer, "datamodule", None) if trainer is not None else None
    for owner in (datamodule, getattr(datamodule, "scenes", None)):
        value = getattr(owner, name, None) if owner is not None else None
        if value is not None:
            return value
    return None
