"""Config helpers: errors that say what to change, flattening for MLflow
params, and instantiation of optional groups."""
from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, ListConfig, OmegaConf

from .numbers import is_int, is_number


class ConfigError(ValueError):
    """A configuration that cannot work; the message names the key and the fix."""


def to_container(cfg: Any) -> Any:
    """Plain dicts/lists from an OmegaConf node (interpolations resolved)."""
    if isinstance(cfg, (DictConfig, ListConfig)):
        return OmegaConf.to_container(cfg, resolve=True)
    return cfg


def flatten(cfg: Any, prefix: str = "", sep: str = ".", max_len: int = 500) -> dict[str, str]:
    """Dotted ``key -> str(value)`` pairs of a nested config (MLflow params).

    Lists become their string form; values are cut to ``max_len`` characters
    (MLflow refuses longer params).
    """
    if isinstance(cfg, DictConfig) and not prefix and "hydra" in cfg:
        cfg = OmegaConf.masked_copy(cfg, [k for k in cfg if k != "hydra"])  # Hydra's own node is not a param
    cfg = to_container(cfg)
    out: dict[str, str] = {}
    if isinstance(cfg, Mapping):
        for key, value in cfg.items():
            name = f"{prefix}{sep}{key}" if prefix else str(key)
            if isinstance(value, Mapping) and value:
                out.update(flatten(value, name, sep, max_len))
            else:
                out[name] = str(value)[:max_len]
    else:
        out[prefix or "value"] = str(cfg)[:max_len]
    return out


def enabled(node: Any) -> bool:
    """A config group counts as on unless it is missing, null or says ``enabled: false``."""
    if node is None:
        return False
    if isinstance(node, (DictConfig, Mapping)):
        return bool(node.get("enabled", True)) and len(node) > 0
    return bool(node)


_UNSET = object()


def require_number(cfg: Any, key: str, low: float, *, integer: bool = False, null: bool = False,
                   high: float | None = None) -> None:
    """Raise ``ConfigError`` naming ``key`` unless ``cfg.<key>`` is a number in [low, high] (or null when allowed).

    An absent key passes (the group does not have it); so does a value whose interpolation
    resolves only inside a Hydra run.
    """
    value = OmegaConf.select(cfg, key, default=_UNSET, throw_on_resolution_failure=False)
    if value is _UNSET or (value is None and not OmegaConf.is_missing(cfg, key) and null):
        return
    ok = (is_int(value) if integer else is_number(value)) and value == value and value >= low
    ok = ok and (high is None or value <= high)
    if not ok:
        what = "a whole number" if integer else "a number"
        span = f">= {low:g}" if high is None else f"in [{low:g}, {high:g}]"
        raise ConfigError(f"{key}={value!r}: expected {what} {span}{' or null' if null else ''}")


def require_choice(cfg: Any, key: str, choices: tuple) -> None:
    """Raise ``ConfigError`` naming ``key`` unless ``cfg.<key>`` (when present) is one of ``choices``."""
    value = OmegaConf.select(cfg, key, default=_UNSET, throw_on_resolution_failure=False)
    if value is not _UNSET and value not in choices:
        raise ConfigError(f"{key}={value!r}: expected one of {list(choices)}")


def load_group_config(config_dir: Path | str, group: str, name: str) -> DictConfig:
    """``<config_dir>/<group>/<name>.yaml`` with its defaults list applied, as Hydra composes it.

    For code that reads a config without Hydra's composition (``src.reconstruct.load_config``).
    The defaults list may name other options of the same group and ``_self_``.
    """
    path = Path(config_dir) / group / f"{name}.yaml"
    if not path.is_file():
        options = sorted(p.stem for p in (Path(config_dir) / group).glob("*.yaml"))
        raise ConfigError(f"{group}={name}: no {path}; choose one of {options}")
    own = OmegaConf.load(path)
    defaults = list(own.pop("defaults", []) or [])
    if "_self_" not in defaults:
        defaults.append("_self_")
    merged = OmegaConf.create()
    for entry in defaults:
        if not isinstance(entry, str):
            raise ConfigError(f"{path}: defaults entry {entry!r}: only names of {group}/ options and _self_ are supported here")
        merged = OmegaConf.merge(merged, own if entry == "_self_" else load_group_config(config_dir, group, entry))
    return merged
