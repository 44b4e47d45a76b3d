"""Checkpoints of the denoiser (format ``pdmsim.checkpoint/1``), saved atomically, loaded safely.

A checkpoint is one ``torch.save`` of a dict of plain types and tensors:

- ``format``: ``"pdmsim.checkpoint/1"``
- ``config``: ``ModelConfig.to_dict()`` (horizon, sigma_data/min/max, network sizes)
- ``state_dict``: the EMA weights (what sampling uses)
- ``meta``: provenance (datasets with sha256 and counts, the command, steps, losses, time)
- ``train_state`` (optional): what ``pdmsim train --resume`` needs (online weights, optimizer,
  step, RNG states, elapsed time). The shipped file leaves it out.

``load_checkpoint`` reads with ``torch.load(weights_only=True)`` (no code runs from the file)
and refuses a missing, corrupt or truncated file, another format, or weights that do not fit
their config, with an ``InputError`` of one line naming the file.
"""
from __future__ import annotations

from pathlib import Path

import torch

from pdmsim.errors import InputError
from pdmsim.fileio import atomic_path

from .denoiser import Denoiser, ModelConfig

FORMAT = "pdmsim.checkpoint/1"
DEFAULT_CHECKPOINT = Path(__file__).resolve().parents[2] / "assets" / "checkpoints" / "pdm-default.pt"


def save_checkpoint(path: str | Path, state_dict: dict, config: ModelConfig, meta: dict,
                    train_state: dict | None = None) -> None:
    """Write a checkpoint atomically (``state_dict``: the weights to sample with, e.g. EMA)."""
    obj = {"format": FORMAT, "config": config.to_dict(),
           "state_dict": {k: v.detach().cpu() for k, v in state_dict.items()}, "meta": meta}
    if train_state is not None:
        obj["train_state"] = train_state
    with atomic_path(path) as tmp:
        torch.save(obj, tmp)


def read_checkpoint(path: str | Path) -> dict:
    """The checkpoint's dict, its format and config checked; raises ``InputError``."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such checkpoint file")
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises several types for corrupt or truncated files
        raise InputError(f"{path}: not a readable checkpoint (corrupt or truncated: {type(err).__name__})") from None
    if not isinstance(obj, dict) or "format" not in obj:
        raise InputError(f"{path}: not a pdmsim checkpoint (no format field)")
    if obj["format"] != FORMAT:
        raise InputError(f"{path}: format: expected {FORMAT!r}, got {obj['format']!r}")
    for key in ("config", "state_dict", "meta"):
        if not isinstance(obj.get(key), dict):
            raise InputError(f"{path}: missing or malformed {key!r}")
    try:
        obj["config"] = ModelConfig.from_dict(obj["config"])
    except (TypeError, KeyError, ValueError) as err:
        raise InputError(f"{path}: config: {err}") from None
    return obj


def build_model(path: str | Path, config: ModelConfig, state_dict: dict, device="cpu") -> Denoiser:
    """A ``Denoiser`` of ``config`` holding ``state_dict``; a shape mismatch is an InputError."""
    try:
        model = Denoiser(config)
    except (TypeError, ValueError) as err:
        raise InputError(f"{path}: config: {err}") from None
    try:
        model.load_state_dict(state_dict, strict=True)
    except RuntimeError as err:
        first = str(err).strip().splitlines()
        detail = first[1].strip() if len(first) > 1 else (first[0] if first else "")
        raise InputError(f"{path}: weights do not match the config (other shapes): {detail}") from None
    return model.to(device)


def load_checkpoint(path: str | Path = DEFAULT_CHECKPOINT, device="cpu") -> tuple[Denoiser, dict]:
    """(the denoiser with the checkpoint's EMA weights, in eval mode, on ``device``; meta)."""
    obj = read_checkpoint(path)
    model = build_model(path, obj["config"], obj["state_dict"], device)
    model.eval()
    meta = dict(obj["meta"])
    meta["config"] = obj["config"].to_dict()
    meta["path"] = str(path)
    return model, meta


def resolve_device(name: str) -> str:
    """"auto" -> "cuda" when torch sees a GPU, else "cpu"; other names unchanged."""
    if name != "auto":
        return name
    return "cuda" if torch.cuda.is_available() else "cpu"
