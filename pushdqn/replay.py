"""Experience replay for Push-DQN: states spilled to disk, proportional prioritisation.

States (224 x 224 colour and height maps) are written once each, compressed, under the run
folder (`replay/states/<id>.npz`, heights as uint16 tenths of a millimetre); a transition holds
two state ids, so consecutive transitions share their states and memory stays bounded by the
in-memory index. When the buffer is full the oldest transition is dropped, and a state file no
transition refers to any more is deleted.

Prioritisation: proportional prioritised replay (Schaul et al. 2016): P(i) ~ p_i^alpha with p_i
the transition's last absolute TD error (new ones get the current maximum, so each is replayed
at least once soon), and importance weights (N P(i))^-beta over the largest any transition in
the buffer could get, (N min P)^-beta, to correct the bias (normalised over the buffer, not the
batch: with one replayed transition per update a batch's own maximum would make every weight 1). Chosen
over VPG's "surprise" ranking because it is a documented, analysable sampler with a bias
correction, and VPG's variant only ever replays from the most recent reward sign. Targets are
not stored: the trainer recomputes each replayed transition's label with the current network
(VPG reused stale labels).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from common.files import atomic_path

HEIGHT_UNIT_M = 1e-4  # heights are stored as uint16 tenths of a millimetre (max 6.5 m)


@dataclass(frozen=True)
class Transition:
    state: int  # state id of s
    action: tuple[int, int, int]  # (direction, row, col)
    reward: float
    next_state: int  # state id of s'
    terminal: bool


class Batch(NamedTuple):
    indices: np.ndarray  # positions in the buffer, for update_priorities
    transitions: list[Transition]
    weights: np.ndarray  # importance-sampling weights, max 1


class StateStore:
    """Compressed heightmap pairs on disk, by integer id."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)

    def path(self, state_id: int) -> Path:
        return self.root / f"{state_id:08d}.npz"

    def save(self, state_id: int, colour: np.ndarray, height_m: np.ndarray) -> None:
        height = np.clip(np.round(height_m / HEIGHT_UNIT_M), 0, np.iinfo(np.uint16).max)
        with atomic_path(self.path(state_id)) as tmp:
            np.savez_compressed(
                tmp, colour=colour.astype(np.uint8), height=height.astype(np.uint16)
            )

    def load(self, state_id: int) -> tuple[np.ndarray, np.ndarray]:
        with np.load(self.path(state_id)) as f:
            return f["colour"], f["height"].astype(np.float32) * np.float32(HEIGHT_UNIT_M)

    def delete(self, state_id: int) -> None:
        self.path(state_id).unlink(missing_ok=True)


class PrioritizedReplay:
    def __init__(
        self,
        store: StateStore,
        capacity: int,
        alpha: float = 0.6,
        beta: float = 0.4,
        epsilon: float = 1e-3,
    ) -> None:
        if capacity < 1:
            raise ValueError(f"replay capacity must be >= 1, got {capacity}")
        self.store, self.capacity = store, capacity
        self.alpha, self.beta, self.epsilon = alpha, beta, epsilon
        self.transitions: list[Transition] = []
        self.priorities = np.zeros(0)
        self.next_state_id = 0
        self._refs: dict[int, int] = {}  # state id -> transitions using it
        # States no transition uses any more. Deleted only by collect_garbage() after a
        # checkpoint: a run resumed from the previous checkpoint may still need them.
        self.garbage: list[int] = []

    def __len__(self) -> int:
        return len(self.transitions)

    def add_state(self, colour: np.ndarray, height_m: np.ndarray) -> int:
        state_id = self.next_state_id
        self.store.save(state_id, colour, height_m)
        self.next_state_id += 1
        return state_id

    def add(self, transition: Transition) -> None:
        top = float(self.priorities.max()) if len(self) else 1.0
        self.transitions.append(transition)
        self.priorities = np.append(self.priorities, top)
        for state_id in (transition.state, transition.next_state):
            self._refs[state_id] = self._refs.get(state_id, 0) + 1
        while len(self.transitions) > self.capacity:
            old = self.transitions.pop(0)
            self.priorities = self.priorities[1:]
            for state_id in (old.state, old.next_state):
                self._refs[state_id] -= 1
                if not self._refs[state_id]:
                    del self._refs[state_id]
                    self.garbage.append(state_id)

    def collect_garbage(self) -> None:
        for state_id in self.garbage:
            self.store.delete(state_id)
        self.garbage = []

    def probabilities(self) -> np.ndarray:
        p = self.priorities**self.alpha
        return p / p.sum()

    def sample(self, batch_size: int, rng: np.random.Generator) -> Batch:
        if not len(self):
            raise ValueError("cannot sample from an empty replay buffer")
        probs = self.probabilities()
        indices = rng.choice(len(self), size=batch_size, p=probs)
        weights = (len(self) * probs[indices]) ** (-self.beta)
        largest = (len(self) * probs.min()) ** (-self.beta)
        return Batch(indices, [self.transitions[i] for i in indices], weights / largest)

    def update_priorities(self, indices: np.ndarray, td_errors: np.ndarray) -> None:
        self.priorities[np.asarray(indices)] = np.abs(np.asarray(td_errors, float)) + self.epsilon

    def state_dict(self) -> dict:
        """Everything but the state files (they are already on disk, written once)."""
        return {
            "transitions": [asdict(t) for t in self.transitions],
            "priorities": self.priorities.copy(),
            "next_state_id": self.next_state_id,
            "capacity": self.capacity,
            "garbage": list(self.garbage),
        }

    def load_state_dict(self, state: dict) -> None:
        self.transitions = [
            Transition(**{**t, "action": tuple(t["action"])}) for t in state["transitions"]
        ]
        self.priorities = np.asarray(state["priorities"], float)
        self.next_state_id = int(state["next_state_id"])
        self.garbage = list(state.get("garbage", []))
        self._refs = {}
        for t in self.transitions:
            for state_id in (t.state, t.next_state):
                self._refs[state_id] = self._refs.get(state_id, 0) + 1
