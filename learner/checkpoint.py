"""Checkpoints: an algorithm's state dict and the resolved config, saved by torch, loaded safely."""

from __future__ import annotations

import os
import tomllib
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from configs.errors import HamrlError
from configs.run import RunConfig, config_from_data
from configs.schema import dump_toml

if TYPE_CHECKING:
    from learner.base import Algorithm

FORMAT = 1


class CheckpointError(HamrlError):
    """A checkpoint file is missing, unreadable or of another format."""


def to_tensors(obj: Any) -> Any:
    """numpy arrays (anywhere in dicts/lists) as tensors, so ``weights_only`` loading accepts it."""
    if isinstance(obj, np.ndarray):
        return torch.from_numpy(np.array(obj, copy=True))
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, dict):
        return {k: to_tensors(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(to_tensors(v) for v in obj)
    return obj


def save_checkpoint(
    path: str | Path, algorithm: Algorithm, cfg: RunConfig, extra: dict[str, Any] | None = None
) -> Path:
    """Write ``{format, config (TOML text), algo, state, extra}`` atomically to ``path``."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": FORMAT,
        "config": dump_toml(cfg),
        "algo": cfg.train.algo,
        "state": to_tensors(algorithm.state_dict()),
        "extra": to_tensors(extra or {}),
    }
    tmp = p.with_suffix(p.suffix + ".tmp")
    torch.save(payload, tmp)
    os.replace(tmp, p)
    return p


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """The payload of a checkpoint, loaded with ``weights_only=True`` (no arbitrary pickles)."""
    p = Path(path)
    if not p.is_file():
        raise CheckpointError(f"checkpoint {str(p)!r} does not exist")
    try:
        payload = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises several types for corrupt or unsafe files
        raise CheckpointError(f"checkpoint {str(p)!r} cannot be loaded: {exc}") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"checkpoint {str(p)!r} is not a format-{FORMAT} HAMRL checkpoint")
    return payload


def config_of(payload: dict[str, Any]) -> RunConfig:
    """The resolved run config stored in a checkpoint (in this version's keys)."""
    return config_from_data(tomllib.loads(payload["config"]))


def actor_state(arrays: dict[str, np.ndarray]) -> dict[str, Any]:
    """A torch ``HybridActor`` state dict from exported actor arrays (``p.<name>``)."""
    import torch

    return {k[2:]: torch.from_numpy(np.array(v)) for k, v in arrays.items() if k.startswith("p.")}
