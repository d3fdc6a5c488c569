"""Push-DQN training: a few iterations run and log; a stopped run resumes with the very actions
and losses of an uninterrupted one; updates on a fixed batch reduce the loss."""

from __future__ import annotations

import json
import logging
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from pushdqn.checkpoint import load_checkpoint
from pushdqn.config import PushDQNConfig
from pushdqn.errors import PushDQNError
from pushdqn.policy import PushQNet
from pushdqn.replay import PrioritizedReplay, StateStore, Transition
from pushdqn.train import Learner, epsilon_at, train
from tests.conftest import tiny_env

LOG = logging.getLogger("test")
CFG = PushDQNConfig(
    iterations=6,
    trunk="light",
    min_objects=4,
    max_objects=6,
    max_pushes=4,
    lr=1e-3,
    replay_batch=2,
    checkpoint_every=3,
    plot_every=3,
    threads=2,
    precision="fp32",
)


def _oracle(depth_m, instance_ids, n_objects):
    # A stand-in scorer: the fraction of objects visible, so pushes change M.
    visible = len(np.unique(instance_ids[instance_ids > 0]))
    score = SimpleNamespace(
        score=visible / n_objects - 0.5, n_true=visible, n_false_neg=n_objects - visible
    )
    return SimpleNamespace(score=score, prediction=None)


@pytest.fixture(scope="module")
def env(blocks_assets):
    e = tiny_env(blocks_assets, _oracle, image_size=192, max_pushes=4, success_threshold=0.6)
    yield e
    e.close()


def _log(run_dir: Path) -> list[dict]:
    return [json.loads(line) for line in (run_dir / "iterations.jsonl").read_text().splitlines()]


def test_epsilon_decays_from_one_half_to_one_tenth():
    assert epsilon_at(0, CFG) == 0.5
    assert epsilon_at(1000, CFG) == pytest.approx(0.5 * 0.9998**1000)
    assert epsilon_at(100_000, CFG) == 0.1


def test_stopped_training_resumes_with_the_same_actions_and_losses(env, tmp_path):
    full = train(env, tmp_path / "full", CFG, seed=0, log=LOG)
    assert full["iterations"] == 6
    train(env, tmp_path / "resumed", CFG, seed=0, log=LOG, stop_after=3)
    train(env, tmp_path / "resumed", CFG, seed=0, log=LOG)
    a, b = _log(tmp_path / "full"), _log(tmp_path / "resumed")
    assert [r["iteration"] for r in b] == list(range(1, 7))
    assert [r["action"] for r in a] == [r["action"] for r in b]
    assert [r["loss"] for r in a] == [r["loss"] for r in b]
    assert all(np.isfinite(r["loss"]) for r in a)
    assert (tmp_path / "full" / "failure_rate.png").is_file()
    # Resumed from, and written as, the versioned format (pushdqn.checkpoint).
    assert load_checkpoint(tmp_path / "resumed" / "checkpoints" / "last.pt")["iteration"] == 6


GREEDY = replace(CFG, epsilon_start=0.0, epsilon_end=0.0)


def test_a_greedy_run_maps_each_state_once_and_resumes_with_its_choice(env, tmp_path, monkeypatch):
    """Acting greedily reads the push from the newest label's map of the state (the checkpoint
    keeps it): the loop maps a state itself only at an episode's start, and a run stopped
    between a label and the action it chose resumes with the same actions and losses."""
    calls = {"maps": 0, "labels": 0}
    q_map, label_and_choice = Learner.q_map, Learner.label_and_choice

    def counted_map(self, *args, **kwargs):
        calls["maps"] += 1
        return q_map(self, *args, **kwargs)

    def counted_label(self, t, store):
        calls["labels"] += not t.terminal  # each maps s' once (no target network here)
        return label_and_choice(self, t, store)

    monkeypatch.setattr(Learner, "q_map", counted_map)
    monkeypatch.setattr(Learner, "label_and_choice", counted_label)
    train(env, tmp_path / "full", GREEDY, seed=0, log=LOG)
    full = _log(tmp_path / "full")
    assert not any(r["explored"] for r in full)
    assert calls["maps"] - calls["labels"] == len({r["episode"] for r in full})
    train(env, tmp_path / "resumed", GREEDY, seed=0, log=LOG, stop_after=3)
    assert load_checkpoint(tmp_path / "resumed" / "checkpoints" / "last.pt")["choice"] is not None
    train(env, tmp_path / "resumed", GREEDY, seed=0, log=LOG)
    resumed = _log(tmp_path / "resumed")
    assert [r["action"] for r in full] == [r["action"] for r in resumed]
    assert [r["loss"] for r in full] == [r["loss"] for r in resumed]


class _OracleIn:
    """The oracle, as a scorer that runs in `precision`."""

    def __init__(self, precision: str) -> None:
        self.precision = precision

    def __call__(self, depth_m, instance_ids, n_objects):
        return _oracle(depth_m, instance_ids, n_objects)


def test_a_run_resumes_only_in_the_precisions_it_began_with(env, tmp_path):
    # 'auto' resolves to bf16 on a Xeon with AMX and to fp32 on an AVX2-only EPYC: a run moved
    # between them must not switch halfway, and its checkpoint must survive the refusal.
    env.score_fn = _OracleIn("fp32")
    try:
        train(env, tmp_path, CFG, seed=0, log=LOG, stop_after=3)
        ckpt = tmp_path / "checkpoints" / "last.pt"
        assert load_checkpoint(ckpt)["precisions"] == {
            "pushdqn.precision": "fp32",
            "pushdqn.scorer_precision": "fp32",
        }
        before = ckpt.read_bytes()
        with pytest.raises(PushDQNError, match=r"in bf16 here \(pushdqn\.precision;"):
            train(env, tmp_path, replace(CFG, precision="bf16"), seed=0, log=LOG)
        env.score_fn = _OracleIn("bf16")
        with pytest.raises(PushDQNError, match=r"in bf16 here \(pushdqn\.scorer_precision;"):
            train(env, tmp_path, CFG, seed=0, log=LOG)
        assert ckpt.read_bytes() == before
        env.score_fn = _OracleIn("fp32")
        assert train(env, tmp_path, CFG, seed=0, log=LOG)["iterations"] == 6
    finally:
        env.score_fn = _oracle


def test_a_finished_run_asked_for_more_continues_as_one_long_run(env, tmp_path):
    from pushdqn.errors import PushDQNError

    full = tmp_path / "full"
    train(env, full, CFG, seed=0, log=LOG)
    short = tmp_path / "extended"
    assert train(env, short, replace(CFG, iterations=4), seed=0, log=LOG)["iterations"] == 4
    assert train(env, short, CFG, seed=0, log=LOG)["iterations"] == 6
    a, b = _log(full), _log(short)
    assert [r["action"] for r in a] == [r["action"] for r in b]
    assert [r["loss"] for r in a] == [r["loss"] for r in b]
    # Asking for fewer iterations than the checkpoint holds is refused, with the fix.
    with pytest.raises(PushDQNError, match="past the 5 asked.*pushdqn.iterations=6 or more") as e:
        train(env, short, replace(CFG, iterations=5), seed=0, log=LOG)
    assert "pipelines run train-pushdqn --force --set pushdqn.iterations=5" in str(e.value)


def test_a_non_terminal_label_bootstraps_from_the_online_choice(tmp_path):
    """Eq. 3: r + gamma Q(s', a*), a* the argmax of the online network's map of s'; with a target
    network, Q(s', a*) is the target's value at that push (double DQN)."""
    torch.manual_seed(0)
    store = StateStore(tmp_path)
    rng = np.random.default_rng(1)
    replay = PrioritizedReplay(store, 10)
    colour = rng.integers(0, 255, (64, 64, 3), dtype=np.uint8)
    height = rng.uniform(0, 0.05, (64, 64)).astype(np.float32)
    s0 = replay.add_state(colour, height)
    s1 = replay.add_state(colour[::-1].copy(), height[::-1].copy())
    t = Transition(s0, (0, 1, 1), 0.25, s1, False)
    online, target = PushQNet("light").eval(), PushQNet("light").eval()
    next_colour, next_height = store.load(s1)  # as stored: heights are quantised on disk
    with torch.no_grad():
        args = (torch.from_numpy(next_colour)[None], torch.from_numpy(next_height)[None])
        q_online, q_target_net = online(*args)[0], target(*args)[0]
    k, r, c = np.unravel_index(int(torch.argmax(q_online)), tuple(q_online.shape))
    assert float(q_target_net[k, r, c]) != pytest.approx(float(q_online[k, r, c]), abs=1e-4)

    def label(target_net: PushQNet | None) -> float:
        opt = torch.optim.SGD(online.parameters(), lr=0.0)
        learner = Learner(online, target_net, opt, CFG, torch.device("cpu"), "fp32")
        return learner.label_and_choice(t, store)[0]

    gamma = CFG.gamma
    assert label(None) == pytest.approx(0.25 + gamma * float(q_online.max()), rel=1e-5)
    assert label(target) == pytest.approx(0.25 + gamma * float(q_target_net[k, r, c]), rel=1e-4)


def test_updates_on_a_fixed_batch_move_q_to_the_labels(tmp_path):
    torch.manual_seed(0)
    store = StateStore(tmp_path)
    rng = np.random.default_rng(0)
    replay = PrioritizedReplay(store, 10)
    ids = [
        replay.add_state(
            rng.integers(0, 255, (64, 64, 3), dtype=np.uint8),
            rng.uniform(0, 0.05, (64, 64)).astype(np.float32),
        )
        for _ in range(3)
    ]
    batch = [
        Transition(ids[0], (3, 10, 20), 1.0, ids[1], True),
        Transition(ids[1], (9, 40, 5), -0.5, ids[2], True),
    ]
    net = PushQNet("light")
    cfg = replace(CFG, lr=1e-2)
    learner = Learner(
        net,
        None,
        torch.optim.SGD(net.parameters(), lr=1e-2, momentum=0.9),
        cfg,
        torch.device("cpu"),
        "fp32",
    )

    def q_executed() -> np.ndarray:
        """Q of each transition's executed push, as the update sees it (train mode)."""
        net.train()
        out = []
        for t in batch:
            colour, height = store.load(t.state)
            with torch.no_grad():
                q = net(
                    torch.from_numpy(colour)[None],
                    torch.from_numpy(height)[None],
                    directions=[t.action[0]],
                )
            out.append(float(q[0, 0, t.action[1], t.action[2]]))
        return np.array(out)

    rewards = np.array([t.reward for t in batch])
    before = q_executed()
    # Both transitions are terminal, so Eq. 3's label is the reward: the first loss is the
    # Huber loss of Q - r, and the TD errors are Q - r.
    loss, td, _ = learner.update(batch, np.ones(2), store)
    delta = np.abs(before - rewards)
    d = cfg.huber_delta
    huber = np.where(delta < d, 0.5 * delta**2, d * (delta - 0.5 * d))
    assert loss == pytest.approx(huber.mean(), rel=1e-4)
    np.testing.assert_allclose(td, before - rewards, rtol=1e-4, atol=1e-6)
    for _ in range(24):
        learner.update(batch, np.ones(2), store)
    assert (np.abs(q_executed() - rewards) < delta).all()  # each Q moved towards its label
    # The TD errors become the transitions' priorities.
    for t in batch:
        replay.add(t)
    _, td, _ = learner.update(batch, np.ones(2), store)
    replay.update_priorities(np.array([0, 1]), td)
    assert replay.priorities == pytest.approx(np.abs(td) + replay.epsilon)
