"""The Push-DQN checkpoint format: a round trip, and a clear error for every file it cannot use."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pushdqn.checkpoint import FORMAT, load_checkpoint, save_checkpoint
from pushdqn.errors import CheckpointError, PushDQNError
from pushdqn.policy import PushQNet


def _state() -> dict:
    torch.manual_seed(0)
    return {
        "net": PushQNet("light").state_dict(),
        "trunk": "light",
        "config": {"precision": "fp32"},
        "iteration": 7,
        "rng": {"numpy": np.random.default_rng(3).bit_generator.state},
    }


def test_a_checkpoint_reads_back_as_written_with_its_format(tmp_path):
    state = _state()
    save_checkpoint(tmp_path / "checkpoints" / "last.pt", state)
    loaded = load_checkpoint(tmp_path / "checkpoints" / "last.pt")
    assert loaded["format"] == FORMAT == "pushdqn-checkpoint/2"
    assert set(loaded) == {"format", *state}
    assert loaded["iteration"] == 7 and loaded["trunk"] == "light"
    assert loaded["rng"] == state["rng"]
    for key, tensor in state["net"].items():
        assert torch.equal(loaded["net"][key], tensor), key


def test_a_trained_network_acts_from_its_checkpoint(tmp_path):
    from pushdqn.eval_policies import QPolicy
    from pushdqn.train import greedy_push

    state = _state()
    save_checkpoint(tmp_path / "last.pt", state)
    policy = QPolicy(tmp_path / "last.pt", device="cpu")
    assert policy.trained_iterations == 7 and policy.precision == "fp32"
    for key, tensor in policy.net.state_dict().items():
        assert torch.equal(tensor, state["net"][key]), key
    rng = np.random.default_rng(0)
    obs = {
        "colour": rng.integers(0, 256, (32, 32, 3), dtype=np.uint8),
        "height_m": rng.uniform(0.0, 0.05, (32, 32)).astype(np.float32),
    }
    # The push is the argmax of the saved network's Q-map on this observation.
    net = PushQNet("light")
    net.load_state_dict(state["net"])
    with torch.no_grad():
        q = net.eval()(
            torch.from_numpy(obs["colour"])[None], torch.from_numpy(obs["height_m"])[None]
        )
    assert policy.act(obs, np.random.default_rng(1)) == greedy_push(q[0].float())


def test_no_repeat_takes_its_next_best_push_while_the_scene_stays_unchanged(tmp_path):
    """dqn-no-repeat: in a scene its pushes have not changed (Eq. 2's test) it makes its best
    push not yet made there; a changed scene or a new episode starts afresh. The plain policy
    repeats its push."""
    from pushdqn.eval_policies import QPolicy, policy_spec
    from pushdqn.train import greedy_push

    state = _state()
    save_checkpoint(tmp_path / "last.pt", state)
    spec = policy_spec(f"dqn-no-repeat:{tmp_path / 'last.pt'}")
    assert spec.no_repeat and spec.deterministic and spec.slug.startswith("dqn-no-repeat-")
    assert spec.label.endswith(", no push repeated unchanged)")
    plain = QPolicy(tmp_path / "last.pt", device="cpu")
    rule = QPolicy(tmp_path / "last.pt", device="cpu", no_repeat=True)
    net = PushQNet("light")
    net.load_state_dict(state["net"])
    rng = np.random.default_rng(0)
    height = rng.uniform(0.0, 0.05, (32, 32)).astype(np.float32)
    colour = rng.integers(0, 256, (32, 32, 3), dtype=np.uint8)

    def q_of(h: np.ndarray) -> torch.Tensor:
        with torch.no_grad():
            return net.eval()(torch.from_numpy(colour)[None], torch.from_numpy(h)[None])[0]

    def best(h: np.ndarray, made: list) -> object:
        q = q_of(h).clone()
        for p in made:  # each push made rules out its direction within 5 cells (1 cm)
            q[p.direction, max(0, p.row - 5) : p.row + 6, max(0, p.col - 5) : p.col + 6] = -1e9
        return greedy_push(q)

    obs = {"colour": colour, "height_m": height}
    first = best(height, [])
    assert plain.act(obs, rng) == plain.act(obs, rng) == first
    rule.start_episode()
    assert rule.act(obs, rng) == first
    second = rule.act(obs, rng)
    assert second == best(height, [first]) != first
    apart = max(abs(second.row - first.row), abs(second.col - first.col)) > 5
    assert second.direction != first.direction or apart  # no neighbour of the first push
    nudged = height.copy()
    nudged[:2, :] += 0.02  # 64 cells moved by 2 cm: still unchanged (300 or fewer)
    assert rule.act({"colour": colour, "height_m": nudged}, rng) == best(nudged, [first, second])
    moved = height + 0.02  # every cell: changed, so nothing is excluded
    assert rule.act({"colour": colour, "height_m": moved}, rng) == best(moved, [])
    rule.start_episode()
    assert rule.act(obs, rng) == first


@pytest.mark.parametrize("trained_channels_last", [True, False, None])
def test_a_network_acts_in_the_layout_it_trained_in(tmp_path, trained_channels_last):
    """bf16 rounds differently per memory layout, so the benchmark acts in the training's; a
    checkpoint from before the setting (None) trained contiguous."""
    from pushdqn.eval_policies import QPolicy

    state = _state()
    if trained_channels_last is not None:
        state["config"]["channels_last"] = trained_channels_last
    save_checkpoint(tmp_path / "last.pt", state)
    net = QPolicy(tmp_path / "last.pt", device="cpu").net
    convs = [p for p in net.parameters() if p.dim() == 4 and p.shape[1] > 1 and p.shape[-1] > 1]
    assert convs
    layout = torch.channels_last if trained_channels_last else torch.contiguous_format
    assert all(p.is_contiguous(memory_format=layout) for p in convs)
    if trained_channels_last:  # really transposed, not a shape that is both at once
        assert not any(p.is_contiguous() for p in convs)


def test_a_missing_checkpoint_says_how_to_make_one(tmp_path):
    with pytest.raises(CheckpointError, match="no Q-network checkpoint .*train-pushdqn"):
        load_checkpoint(tmp_path / "none.pt")


def test_a_truncated_checkpoint_is_refused(tmp_path):
    save_checkpoint(tmp_path / "last.pt", _state())
    data = (tmp_path / "last.pt").read_bytes()
    (tmp_path / "cut.pt").write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="cannot read Q-network checkpoint"):
        load_checkpoint(tmp_path / "cut.pt")


def test_a_foreign_file_is_refused_naming_what_to_use(tmp_path):
    torch.save({"format": "maskrg-checkpoint/1", "model": {}}, tmp_path / "maskrg.pt")
    with pytest.raises(CheckpointError, match="not a train-pushdqn checkpoint.*maskrg-checkpoint"):
        load_checkpoint(tmp_path / "maskrg.pt")
    torch.save(torch.zeros(3), tmp_path / "tensor.pt")
    with pytest.raises(CheckpointError, match="a Tensor"):
        load_checkpoint(tmp_path / "tensor.pt")


def test_other_versions_are_refused_with_the_fix(tmp_path):
    torch.save({"format": "pushdqn-checkpoint/1", **_state()}, tmp_path / "old.pt")
    with pytest.raises(CheckpointError, match="format 'pushdqn-checkpoint/1'.*--force"):
        load_checkpoint(tmp_path / "old.pt")
    # Written before the format was versioned: the same keys, no "format".
    torch.save(_state(), tmp_path / "unversioned.pt")
    with pytest.raises(PushDQNError, match="before its format was versioned.*--force"):
        load_checkpoint(tmp_path / "unversioned.pt")
