"""Mask-RG checkpoints: one torch file holding everything to resume training or to use the model.

    format         "maskrg-checkpoint/1"
    model          the state dict
    model_config   ModelConfig as a dict, and native_size: enough to rebuild the network
    preprocessing  Preprocessing as a dict: the scorer reproduces the input exactly
    optimizer, scheduler, epoch, iteration, rng (torch CPU and CUDA states), best (metric, value,
    iteration), config (the resolved maskrg section), dataset (name and path it trained on)

Files are written to a temporary name and renamed, so a kill mid-save leaves the previous one.
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch

from common.files import atomic_path
from maskrg.config import ModelConfig
from maskrg.data import Preprocessing
from maskrg.errors import CheckpointError
from maskrg.model import build_model

FORMAT = "maskrg-checkpoint/1"


def save_checkpoint(path: Path, state: dict[str, Any]) -> None:
    with atomic_path(Path(path)) as tmp:
        torch.save({"format": FORMAT, **state}, tmp)


def load_checkpoint(path: Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(
            f"checkpoint {path} does not exist; train one with `pipelines run train-maskrg` "
            "(its run folder holds checkpoints/best.pt and last.pt)"
        )
    try:
        # Our own files: optimizer and RNG states are plain tensors and dicts, but the config
        # dicts hold tuples, so weights_only=True would refuse nothing of ours yet cost clarity.
        state = torch.load(path, map_location=map_location, weights_only=False)
    except Exception as exc:  # a truncated or foreign file: torch raises several kinds
        raise CheckpointError(
            f"cannot read checkpoint {path}: {exc}. Is it a complete .pt file?"
        ) from None
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        found = state.get("format") if isinstance(state, dict) else type(state).__name__
        raise CheckpointError(
            f"{path} is not a Mask-RG checkpoint (format {found!r}, expected {FORMAT!r})"
        )
    return state


def model_meta(model_config: ModelConfig, native_size: int, preprocessing: Preprocessing) -> dict:
    return {
        "model_config": asdict(model_config),
        "native_size": int(native_size),
        "preprocessing": preprocessing.to_dict(),
    }


def model_config_of(state: dict) -> ModelConfig:
    data = dict(state["model_config"])
    for key in ("anchor_sizes", "anchor_aspect_ratios"):
        data[key] = tuple(data[key])
    return ModelConfig(**data)


def load_model(
    path: Path, device: str | torch.device = "cpu"
) -> tuple[torch.nn.Module, Preprocessing, dict]:
    """A frozen (eval mode) model, its preprocessing, and the checkpoint's other fields."""
    state = load_checkpoint(path)
    model = build_model(model_config_of(state), state["native_size"])
    model.load_state_dict(state["model"])
    model.eval().to(device)
    for p in model.parameters():
        p.requires_grad_(False)
    meta = {k: v for k, v in state.items() if k not in ("model", "optimizer", "scheduler", "rng")}
    return model, Preprocessing.from_dict(state["preprocessing"]), meta
