"""Push-DQN checkpoints: one torch file holding everything to resume training exactly or to act
with the trained Q-network.

    format      "pushdqn-checkpoint/2"
    net         the Q-network's state dict (pushdqn.policy.PushQNet)
    trunk       its trunk ("light" or "densenet121"): enough, with `net`, to rebuild it
    config      the resolved [pushdqn] section as a dict (its precision is the one to act with)
    precisions  what the Q-network and the scorer ran in ({"pushdqn.precision": "bf16", ...}):
                'auto' resolves by the machine, and a resumed run must keep them
    iteration   training iterations done; episode: the episode under way
    target      the target network's state dict (None without one)
    optimizer, replay (the replay index), env (the episode's MuJoCo state, None between
    episodes), state_id (the current state in the replay store), rng (numpy and torch states)

Files are written to a temporary name and renamed, so a kill mid-save leaves the previous one.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from common.files import atomic_path
from pushdqn.errors import CheckpointError

FORMAT = "pushdqn-checkpoint/2"  # 2: GroupNorm and dilated layers in the light trunk
FORMAT_PREFIX = "pushdqn-checkpoint/"
WHERE = "data/runs/train-pushdqn/<run>/checkpoints/last.pt"
RETRAIN = "retrain with `pipelines run train-pushdqn --force`"


def save_checkpoint(path: Path, state: dict[str, Any]) -> None:
    with atomic_path(Path(path)) as tmp:
        torch.save({"format": FORMAT, **state}, tmp)


def load_checkpoint(path: Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """The checkpoint's dict; a CheckpointError naming the fix for a missing, unreadable,
    foreign or older file."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(
            f"no Q-network checkpoint at {path}: train one with `pipelines run train-pushdqn` "
            f"(its run folder holds checkpoints/last.pt, e.g. {WHERE})"
        )
    try:
        # Our own files: the replay index and RNG states are plain dicts and arrays, which
        # weights_only=True would refuse.
        state = torch.load(path, map_location=map_location, weights_only=False)
    except Exception as exc:  # a truncated or foreign file: torch raises several kinds
        raise CheckpointError(
            f"cannot read Q-network checkpoint {path} ({exc}): is it a complete .pt file? "
            f"Copy it again or {RETRAIN}"
        ) from None
    check_format(path, state)
    return state


def check_format(path: Path, state: Any) -> None:
    """Refuse anything but a current-format checkpoint, saying what it is instead."""
    found = state.get("format") if isinstance(state, dict) else None
    if found == FORMAT:
        return
    if isinstance(found, str) and found.startswith(FORMAT_PREFIX):
        raise CheckpointError(
            f"{path} is a Push-DQN checkpoint of format {found!r}; this version reads {FORMAT!r}: "
            f"{RETRAIN}, or use it with the version of the code that wrote it"
        )
    if isinstance(state, dict) and found is None and {"net", "trunk"} <= set(state):
        raise CheckpointError(
            f"{path} is a train-pushdqn checkpoint from before its format was versioned "
            f"(no 'format' key; this version reads {FORMAT!r}): {RETRAIN}"
        )
    what = f"format {found!r}" if isinstance(state, dict) else f"a {type(state).__name__}"
    raise CheckpointError(
        f"{path} is not a train-pushdqn checkpoint ({what}, expected {FORMAT!r}): use a "
        f"train-pushdqn run's network, e.g. {WHERE}"
    )
