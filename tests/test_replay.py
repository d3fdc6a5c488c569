"""Replay: compressed states on disk, bounded size, proportional priorities, round trips."""

from __future__ import annotations

import numpy as np
import pytest

from pushdqn.replay import PrioritizedReplay, StateStore, Transition


def _state(rng):
    return rng.integers(0, 255, (8, 8, 3), dtype=np.uint8), rng.uniform(0, 0.1, (8, 8)).astype(
        np.float32
    )


def _fill(replay: PrioritizedReplay, n: int, rng) -> list[int]:
    ids = [replay.add_state(*_state(rng))]
    for k in range(n):
        ids.append(replay.add_state(*_state(rng)))
        replay.add(Transition(ids[-2], (k % 16, 1, 2), float(k), ids[-1], terminal=False))
    return ids


def test_states_round_trip_to_a_tenth_of_a_millimetre(tmp_path):
    store = StateStore(tmp_path)
    colour, height = _state(np.random.default_rng(0))
    store.save(7, colour, height)
    c, h = store.load(7)
    assert np.array_equal(c, colour)
    assert np.abs(h - height).max() <= 0.5e-4 + 1e-7


def test_the_buffer_is_bounded_and_deletes_states_nobody_uses(tmp_path):
    replay = PrioritizedReplay(StateStore(tmp_path), capacity=5)
    ids = _fill(replay, 12, np.random.default_rng(1))
    assert len(replay) == 5
    assert len(list(tmp_path.glob("*.npz"))) == 13  # nothing deleted before a checkpoint
    replay.collect_garbage()
    assert [t.reward for t in replay.transitions] == [7.0, 8.0, 9.0, 10.0, 11.0]
    on_disk = sorted(int(p.stem) for p in tmp_path.glob("*.npz"))
    assert on_disk == ids[7:]  # the 5 transitions' 6 states


def test_new_transitions_get_the_top_priority_and_updates_shift_sampling(tmp_path):
    replay = PrioritizedReplay(StateStore(tmp_path), capacity=100, alpha=1.0)
    _fill(replay, 4, np.random.default_rng(2))
    assert np.all(replay.priorities == 1.0)
    replay.update_priorities(np.array([0, 1, 2, 3]), np.array([0.0, 0.0, 0.0, 9.0]))
    probs = replay.probabilities()
    assert probs[3] == pytest.approx(9.001 / (9.001 + 3 * 0.001))
    batch = replay.sample(200, np.random.default_rng(3))
    assert np.mean(batch.indices == 3) > 0.95
    # Importance weights (N P(i))^-beta over the buffer's largest: rare ones weigh most.
    expected = (4 * probs[batch.indices]) ** -replay.beta / (4 * probs.min()) ** -replay.beta
    assert np.allclose(batch.weights, expected)
    # One replayed transition, as the trainer samples: a common one weighs less than 1.
    one = replay.sample(1, np.random.default_rng(4))
    assert one.indices[0] == 3 and one.weights[0] == pytest.approx((0.001 / 9.001) ** replay.beta)
    assert one.weights[0] < 0.1
    replay.add(Transition(0, (0, 0, 0), 0.0, 1, True))
    assert replay.priorities[-1] == pytest.approx(9.001)


def test_state_dict_round_trip_samples_the_same(tmp_path):
    replay = PrioritizedReplay(StateStore(tmp_path), capacity=10)
    _fill(replay, 6, np.random.default_rng(4))
    replay.update_priorities(np.arange(6), np.linspace(0, 1, 6))
    copy = PrioritizedReplay(StateStore(tmp_path), capacity=10)
    copy.load_state_dict(replay.state_dict())
    a = replay.sample(8, np.random.default_rng(5))
    b = copy.sample(8, np.random.default_rng(5))
    assert np.array_equal(a.indices, b.indices) and a.transitions == b.transitions
    assert np.allclose(a.weights, b.weights)
