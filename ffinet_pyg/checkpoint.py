"""Checkpoints: written atomically, read with ``torch.load(weights_only=True)``.

A checkpoint is a plain dict of tensors, numbers and strings: the model and optimizer
states, the epoch and step reached, every random-number state and the config that built
the model. Loading checks each of these and explains what is wrong in one sentence.
"""

from __future__ import annotations

import random
from pathlib import Path
from typing import Dict, Optional, Union

import numpy as np
import torch

from .config import FFINetConfig
from .files import atomic_torch_save

FORMAT = "ffinet-pyg-checkpoint"
VERSION = 1
PathLike = Union[str, Path]


class CheckpointError(ValueError):
    """A file that is not a usable checkpoint, or one that does not fit the request."""


def rng_state() -> Dict:
    np_state = np.random.get_state()
    state = {"torch": torch.get_rng_state(), "python": random.getstate(),
             "numpy": {"key": torch.from_numpy(np_state[1].astype(np.int64)), "pos": int(np_state[2]),
                       "has_gauss": int(np_state[3]), "cached_gaussian": float(np_state[4])}}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: Dict) -> None:
    torch.set_rng_state(state["torch"])
    py = state["python"]
    random.setstate((py[0], tuple(py[1]), py[2]))
    n = state["numpy"]
    np.random.set_state(("MT19937", n["key"].numpy().astype(np.uint32), n["pos"], n["has_gauss"],
                         n["cached_gaussian"]))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def save_checkpoint(path: PathLike, *, model: torch.nn.Module, optimizer: Optional[torch.optim.Optimizer],
                    config: FFINetConfig, epoch: int, step: int, extra: Optional[Dict] = None,
                    train_model: Optional[torch.nn.Module] = None) -> None:
    """Write a checkpoint atomically (temp file + rename): a crash leaves the old one intact.
    ``model`` holds the weights to evaluate; ``train_model``, where given, the ones training goes
    on from, when they differ (a weight average, ``config.ema_decay``: ``model`` is the average)."""
    state = {"format": FORMAT, "version": VERSION, "model": model.state_dict(),
             "optimizer": optimizer.state_dict() if optimizer is not None else None,
             "config": config.to_dict(), "epoch": int(epoch), "step": int(step), "rng": rng_state(),
             "extra": extra or {}}
    if train_model is not None:
        state["train_model"] = train_model.state_dict()
    atomic_torch_save(state, path)


def load_checkpoint(path: PathLike, map_location: Union[str, torch.device] = "cpu") -> Dict:
    """Read and check a checkpoint; raises :class:`CheckpointError` with the reason."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint file not found")
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # unpickling errors come in many types
        raise CheckpointError(f"{path}: not a readable checkpoint (not a torch file, damaged, or holding "
                              f"objects that safe loading refuses; {type(exc).__name__})") from None
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not an ffinet-pyg checkpoint (no '{FORMAT}' header)")
    if state.get("version") != VERSION:
        raise CheckpointError(f"{path}: checkpoint format version {state.get('version')}, expected {VERSION}")
    try:
        state["config"] = FFINetConfig.from_dict(state["config"], legacy=True)
    except (TypeError, ValueError) as exc:
        raise CheckpointError(f"{path}: its config is not valid here ({exc})") from None
    return state


def config_differences(a: FFINetConfig, b: FFINetConfig, fields=None):
    """``{field: (a, b)}`` for the fields where two configs differ."""
    da, db = a.to_dict(), b.to_dict()
    names = fields if fields is not None else da.keys()
    return {k: (da[k], db[k]) for k in names if da[k] != db[k]}


def load_model_state(model: torch.nn.Module, state: Dict, path: PathLike, key: str = "model") -> None:
    """Load a checkpoint's weights (``key``: ``model``, the ones to evaluate, or ``train_model``),
    turning a key or shape mismatch into one clear sentence."""
    own = model.state_dict()
    theirs = state[key]
    missing = sorted(set(own) - set(theirs))
    unexpected = sorted(set(theirs) - set(own))
    shapes = sorted(k for k in set(own) & set(theirs) if own[k].shape != theirs[k].shape)
    if missing or unexpected or shapes:
        parts = []
        if missing:
            parts.append(f"{len(missing)} weights missing (e.g. {missing[0]})")
        if unexpected:
            parts.append(f"{len(unexpected)} unexpected (e.g. {unexpected[0]})")
        if shapes:
            parts.append(f"{len(shapes)} of another shape (e.g. {shapes[0]}: "
                         f"{tuple(theirs[shapes[0]].shape)} vs {tuple(own[shapes[0]].shape)})")
        raise CheckpointError(f"{path}: the checkpoint does not fit this model configuration: "
                              + "; ".join(parts))
    model.load_state_dict(theirs)
