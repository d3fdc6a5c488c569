"""The policies the benchmark and `pipelines play` run, by name: the baselines and trained
Push-DQN networks (acting greedily, epsilon 0).

Kept out of pushdqn.policy (the network, which training fingerprints) so that an edit here does
not throw away a trained Q-network.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from common.files import file_sha256
from pushdqn.actions import Policy, Push
from pushdqn.errors import BenchmarkError, CheckpointError

# Push-DQN with one rule added to Algorithm 1: in a scene that the last pushes did not change
# (Eq. 2's test: at most 300 heightmap cells moved by more than 1 cm), it takes its best push
# that does not start within the pusher's radius of one made there in the same direction. At
# epsilon 0 in a deterministic simulator a push that changes nothing leaves the same state, and
# the plain greedy network makes it again until the episode ends.
NO_REPEAT = "dqn-no-repeat"
# Recorded in a benchmark's identity: a folder made under another version of the rule is not
# resumed (1: the push alone was ruled out; 2: the pusher's radius around it, same direction).
NO_REPEAT_RULE = 2

BASELINE_LABELS = {
    "heuristic": "Heuristic (highest point)",
    "random": "Random",
    "random-beside": "Random, started beside an object",
    "vpg-heuristic": "VPG push heuristic",
}


@dataclass(frozen=True)
class PolicySpec:
    spec: str  # as configured: heuristic, random, vpg-heuristic, dqn, dqn:PATH
    slug: str  # folder and table name
    label: str
    checkpoint: Path | None  # the Q-network of a dqn policy
    no_repeat: bool = False  # dqn-no-repeat: a push that changed nothing is not made again

    @property
    def deterministic(self) -> bool:
        # Greedy over a Q-map: the same heap gives the same episode. The baselines draw at random.
        return self.checkpoint is not None


def policy_spec(spec: str, dqn_checkpoint: Path | None = None) -> PolicySpec:
    """Resolve a policy name; `dqn` means `dqn_checkpoint` (the train-pushdqn run's network).
    A `dqn:PATH` checkpoint is read here, so a bad file fails before any worker starts."""
    from pushdqn.baselines import BASELINES

    if spec in BASELINES:
        return PolicySpec(spec, spec, BASELINE_LABELS.get(spec, spec), None)
    if spec == NO_REPEAT or spec.startswith(f"{NO_REPEAT}:"):
        plain = policy_spec("dqn" + spec.removeprefix(NO_REPEAT), dqn_checkpoint)
        slug = plain.slug.replace("dqn", NO_REPEAT, 1)
        label = f"{plain.label[:-1]}, no push repeated unchanged)"
        return PolicySpec(spec, slug, label, plain.checkpoint, no_repeat=True)
    if spec == "dqn":
        if dqn_checkpoint is None:
            raise BenchmarkError(
                "policy 'dqn' needs a trained Q-network: run it through `pipelines run "
                "eval-pushdqn` (which trains one) or name one as 'dqn:PATH/TO/last.pt'"
            )
        path = Path(dqn_checkpoint)
        return PolicySpec(spec, "dqn", _dqn_label(check_q_checkpoint(path, spec)), path)
    if spec.startswith("dqn:"):
        path = Path(spec[4:]).expanduser()
        state = check_q_checkpoint(path, spec)
        # Named by content: a retrained or overwritten last.pt gets a folder of its own.
        slug = f"dqn-{file_sha256(path)[:8]}"
        return PolicySpec(spec, slug, _dqn_label(state, path.parent.parent.name), path)
    names = ", ".join([*BASELINES, "dqn", "dqn:CHECKPOINT", NO_REPEAT, f"{NO_REPEAT}:CHECKPOINT"])
    raise BenchmarkError(f"unknown policy {spec!r}: use one of {names}")


def _dqn_label(state: dict, run: str = "") -> str:
    """ "Push-DQN (Condition 3, 10,000 it., run)": the paper's M1 and M2 differ in the thresholds
    they were trained at, so a table row says which, and how long it trained."""
    condition = state.get("config", {}).get("condition")
    parts = [f"Condition {condition}"] if condition is not None else []
    parts += [f"{state.get('iteration', 0):,} it."] + ([run] if run else [])
    return f"Push-DQN ({', '.join(parts)})"


def check_q_checkpoint(path: Path, spec: str) -> dict:
    """Fail here, not in a worker: the file must be a current train-pushdqn checkpoint. Returns
    what it holds."""
    from pushdqn.checkpoint import load_checkpoint

    try:
        return load_checkpoint(path)
    except CheckpointError as exc:
        raise CheckpointError(f"policy {spec!r}: {exc}") from None


class QPolicy:
    """Push-DQN at evaluation: the greedy push of the Q-map (epsilon 0)."""

    def __init__(
        self, checkpoint: Path, device: str = "auto", name: str = "dqn", no_repeat: bool = False
    ) -> None:
        from common.torch_runtime import resolve_device, resolve_precision
        from pushdqn.checkpoint import load_checkpoint
        from pushdqn.policy import PushQNet, memory_format

        self.name, self.no_repeat = name, no_repeat
        self._tried: list[Push] = []  # pushes made since the scene last changed (no_repeat)
        self._last_height: np.ndarray | None = None
        if no_repeat:  # the rule's constants, read once: Eq. 2's change test, the pusher's size
            from pushdqn.env import EnvConfig
            from pushdqn.pusher import PUSHER_RADIUS_M

            paper = EnvConfig()
            self._change = (paper.change_threshold_m, paper.change_pixels)
            self._radius_cells = int(round(PUSHER_RADIUS_M / paper.resolution_m))
        self.device = resolve_device(device)
        state = load_checkpoint(checkpoint, map_location=self.device)
        # The precision and layout it acted with in training (each can change bf16's rounding
        # and so an argmax); a network from before the layout setting trained contiguous.
        config = state.get("config", {})
        self.precision = resolve_precision(config.get("precision", "auto"), self.device)
        layout = memory_format(config.get("channels_last", False), self.device)
        self.net = PushQNet(state["trunk"]).to(self.device, memory_format=layout)
        self.net.load_state_dict(state["net"])
        self.net.eval()
        self.trained_iterations = int(state.get("iteration", 0))

    def act(self, observation: Mapping[str, np.ndarray], rng: np.random.Generator) -> Push:
        import torch

        from common.torch_runtime import autocast
        from pushdqn.train import greedy_push

        colour = torch.from_numpy(np.ascontiguousarray(observation["colour"]))[None]
        height = torch.from_numpy(np.ascontiguousarray(observation["height_m"]))[None]
        with torch.no_grad(), autocast(self.device, self.precision):
            q = self.net(colour.to(self.device), height.to(self.device))[0].float()
        if not self.no_repeat:
            return greedy_push(q)
        if not self._unchanged(observation["height_m"]):
            self._tried = []
        for p in self._tried:
            exclude_around(q, p, self._radius_cells)
        push = greedy_push(q)
        self._tried.append(push)
        self._last_height = np.array(observation["height_m"], copy=True)
        return push

    def start_episode(self) -> None:
        self._tried, self._last_height = [], None

    def _unchanged(self, height_m: np.ndarray) -> bool:
        from pushdqn.heightmap import changed_pixels

        if self._last_height is None:
            return False
        threshold_m, pixels = self._change
        return changed_pixels(self._last_height, height_m, threshold_m) <= pixels


def exclude_around(q, push: Push, r: int) -> None:
    """Rule out `push` and the pushes in its direction that start within `r` cells of it (the
    pusher's radius: the Q-map is smooth, so the next best push is usually one cell away, and a
    push that moved nothing moves nothing from there either)."""
    rows = slice(max(0, push.row - r), push.row + r + 1)
    cols = slice(max(0, push.col - r), push.col + r + 1)
    q[push.direction, rows, cols] = -float("inf")


def make_policy(spec: PolicySpec, device: str = "auto") -> Policy:
    from pushdqn.baselines import BASELINES

    if spec.checkpoint is not None:
        return QPolicy(spec.checkpoint, device, spec.slug, spec.no_repeat)
    return BASELINES[spec.spec]
