"""Push-DQN training: one loop, top to bottom, resumable exactly at any checkpoint.

Per iteration: epsilon-greedy push over the 16 x 224 x 224 Q-map (exploration: pushdqn.explore, by
default a random push from free table into an object), one environment step, the transition into
replay, then one update on a batch of the newest transition and prioritised replayed ones. Each
replayed transition's label is recomputed now (Eq. 3, the online network choosing a' in s', the
target network evaluating it when there is one, no bootstrap past a terminal step), and the Huber
loss is taken on the executed action's pixel only. The newest transition's label maps its s' with
all 16 directions, and the greedy push in s' (the next action when not exploring) is read from
that same map: one full forward pass a state instead of two, so the action is chosen by the
network one update older than the one that then learns from it (the cost of a forward pass,
0.65-0.95 s on two CPU cores, against one small SGD step). Episodes: a random heap of 28-34 objects per
episode (seeded by the episode number); a heap whose initial M already exceeds the success
threshold is skipped; success ends an episode, 30 pushes fail it.

Run folder: checkpoints/last.pt (pushdqn.checkpoint: network, target, optimizer, replay index,
the episode's MuJoCo state, every RNG), replay/states/, iterations.jsonl, episodes.jsonl,
failure_rate.png (Fig. 3: moving average of the episode failure rate over 40 episodes).
"""

from __future__ import annotations

import copy
import logging
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch
import torch.nn.functional as F

from common.runlog import append_jsonl, cut_jsonl, read_jsonl
from common.torch_runtime import (
    autocast,
    precision_change,
    resolve_device,
    resolve_precision,
    set_threads,
)
from pushdqn.actions import Push
from pushdqn.baselines import BASELINES
from pushdqn.checkpoint import load_checkpoint, save_checkpoint
from pushdqn.config import PushDQNConfig
from pushdqn.env import PushEnv
from pushdqn.errors import PushDQNError
from pushdqn.policy import PushQNet, memory_format
from pushdqn.replay import PrioritizedReplay, StateStore, Transition
from pushdqn.reward import q_target

ITERATIONS_LOG = "iterations.jsonl"
EPISODES_LOG = "episodes.jsonl"
FAILURE_WINDOW = 40  # the paper's Fig. 3 moving average
EPISODE_STREAM = 7  # SeedSequence([seed, EPISODE_STREAM, episode]) seeds episode heaps


def epsilon_at(iteration: int, cfg: PushDQNConfig) -> float:
    return max(cfg.epsilon_end, cfg.epsilon_start * cfg.epsilon_decay**iteration)


def heap_seed(seed: int, episode: int) -> int:
    return int(np.random.SeedSequence([seed, EPISODE_STREAM, episode]).generate_state(1)[0])


def _tensors(colour: np.ndarray, height: np.ndarray, device: torch.device):
    return (
        torch.from_numpy(np.ascontiguousarray(colour))[None].to(device),
        torch.from_numpy(np.ascontiguousarray(height))[None].to(device),
    )


def greedy_push(q: torch.Tensor) -> Push:
    """argmax over (direction, row, col) of a 16 x H x W Q-map."""
    k, r, c = np.unravel_index(int(torch.argmax(q)), tuple(q.shape))
    return Push(int(r), int(c), int(k))


class Update(NamedTuple):
    loss: float
    td: np.ndarray  # TD error of each transition: Q - label
    # The greedy push in the first transition's s', by the network before this update (None at
    # a terminal step).
    next_choice: Push | None


@dataclass
class Learner:
    net: PushQNet
    target: PushQNet | None
    optimizer: torch.optim.Optimizer
    cfg: PushDQNConfig
    device: torch.device
    precision: str

    @torch.no_grad()
    def q_map(
        self,
        colour: np.ndarray,
        height: np.ndarray,
        net: PushQNet | None = None,
        directions: list[int] | None = None,
    ) -> torch.Tensor:
        """Q of every push (16 x H x W), or of the given directions only."""
        (net or self.net).eval()
        with autocast(self.device, self.precision):
            q = (net or self.net)(*_tensors(colour, height, self.device), directions=directions)
        return q[0].float()

    @torch.no_grad()
    def label_and_choice(self, t: Transition, store: StateStore) -> tuple[float, Push | None]:
        """Eq. 3's label with the current networks (recomputed at every replay), and a*, the
        online network's greedy push in s' (None when terminal)."""
        if t.terminal:
            return q_target(t.reward, 0.0, True, self.cfg.gamma), None
        colour, height = store.load(t.next_state)
        q = self.q_map(colour, height)
        best = greedy_push(q)
        next_q = float(q[best.direction, best.row, best.col])
        if self.target is not None:  # double DQN: the target network evaluates the online choice
            # in its direction only (a sixteenth of a full map).
            q = self.q_map(colour, height, self.target, directions=[best.direction])
            next_q = float(q[0, best.row, best.col])
        return q_target(t.reward, next_q, False, self.cfg.gamma), best

    def update(
        self, transitions: list[Transition], weights: np.ndarray, store: StateStore
    ) -> Update:
        """One SGD step on the executed pixels."""
        labelled = [self.label_and_choice(t, store) for t in transitions]
        labels = [label for label, _ in labelled]
        self.net.train()
        predicted = []
        for t in transitions:
            colour, height = store.load(t.state)
            direction, row, col = t.action
            with autocast(self.device, self.precision):
                q = self.net(*_tensors(colour, height, self.device), directions=[direction])
            predicted.append(q[0, 0, row, col].float())
        predicted_t = torch.stack(predicted)
        labels_t = torch.tensor(labels, device=self.device)
        per_sample = F.huber_loss(
            predicted_t, labels_t, reduction="none", delta=self.cfg.huber_delta
        )
        loss = (per_sample * torch.tensor(weights, device=self.device, dtype=torch.float32)).mean()
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if self.cfg.grad_clip_norm > 0:
            torch.nn.utils.clip_grad_norm_(self.net.parameters(), self.cfg.grad_clip_norm)
        self.optimizer.step()
        td = (predicted_t.detach() - labels_t).cpu().numpy()
        return Update(float(loss.detach()), td, labelled[0][1])


def check_resumed_precisions(saved: dict, current: dict, ckpt: Path) -> None:
    for key, resolved in current.items():
        if resolved is None:  # a score function that runs no network (a test's oracle)
            continue
        if why := precision_change(saved.get(key), resolved, key, "train-pushdqn"):
            raise PushDQNError(f"{ckpt}: {why}")


def make_optimizer(net: PushQNet, cfg: PushDQNConfig) -> torch.optim.Optimizer:
    if cfg.optimizer == "adamw":
        return torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    return torch.optim.SGD(
        net.parameters(), lr=cfg.lr, momentum=cfg.momentum, weight_decay=cfg.weight_decay
    )


def train(
    env: PushEnv,
    run_dir: Path,
    cfg: PushDQNConfig,
    seed: int,
    log: logging.Logger,
    progress: Callable[[int, int], None] = lambda done, total: None,
    stop_after: int = 0,
) -> dict:
    """Train in `env` (its scorer thresholds set by the caller); resume from run_dir's last
    checkpoint, also a finished run's when more iterations are asked (the run continues as if it
    had been asked for them from the start). `stop_after` > 0 returns after that iteration (tests
    stand it in for a kill)."""
    from pushdqn.plots import plot_failure_rate

    run_dir = Path(run_dir)
    ckpt = run_dir / "checkpoints" / "last.pt"
    device = resolve_device(cfg.device)
    precision = resolve_precision(cfg.precision, device)
    set_threads(cfg.threads)
    torch.manual_seed(seed)
    net = PushQNet(cfg.trunk).to(device, memory_format=memory_format(cfg.channels_last, device))
    target = copy.deepcopy(net) if cfg.target_network else None
    learner = Learner(net, target, make_optimizer(net, cfg), cfg, device, precision)
    store = StateStore(run_dir / "replay" / "states")
    replay = PrioritizedReplay(store, cfg.replay_capacity, cfg.replay_alpha, cfg.replay_beta)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 1]))
    iteration, episode, obs, state_id = 0, 0, None, None
    # The greedy push in the current state, found by the last update's label of it: a state's
    # full 16-direction Q-map is computed once, for the label and the next action together.
    choice: Push | None = None
    # Both resolve by the machine when 'auto'; a resumed run must keep what it began with.
    precisions = {
        "pushdqn.precision": precision,
        "pushdqn.scorer_precision": getattr(env.score_fn, "precision", None),
    }
    if ckpt.is_file():
        # Read on the CPU: set_rng_state takes only CPU tensors (a CUDA-mapped RNG state is
        # refused), and load_state_dict moves weights and optimizer state to the model's device.
        state = load_checkpoint(ckpt, map_location="cpu")
        check_resumed_precisions(state.get("precisions", {}), precisions, ckpt)
        net.load_state_dict(state["net"])
        if target is not None:
            target.load_state_dict(state["target"])
        learner.optimizer.load_state_dict(state["optimizer"])
        replay.load_state_dict(state["replay"])
        rng.bit_generator.state = state["rng"]["numpy"]
        torch.set_rng_state(state["rng"]["torch"])
        iteration, episode, state_id = state["iteration"], state["episode"], state["state_id"]
        choice = Push.from_array(state["choice"]) if state["choice"] is not None else None
        if iteration > cfg.iterations:
            raise PushDQNError(
                f"{ckpt} is at iteration {iteration}, past the {cfg.iterations} asked "
                "(pushdqn.iterations): a run keeps only its last state. Ask for "
                f"pushdqn.iterations={iteration} or more (more continues the run), or train "
                f"anew, which loses them: `pipelines run train-pushdqn --force --set "
                f"pushdqn.iterations={cfg.iterations}` (with your other options)"
            )
        if state["env"] is not None:
            obs, _ = env.set_state(state["env"])
        replay.collect_garbage()
        log.info("resuming from %s at iteration %d (episode %d)", ckpt, iteration, episode)
    cut_jsonl(run_dir / ITERATIONS_LOG, iteration)
    cut_jsonl(run_dir / EPISODES_LOG, iteration)

    def checkpoint() -> None:
        save_checkpoint(
            ckpt,
            {
                "net": net.state_dict(),
                "target": target.state_dict() if target is not None else None,
                "optimizer": learner.optimizer.state_dict(),
                "replay": replay.state_dict(),
                "env": env.get_state() if obs is not None else None,
                "iteration": iteration,
                "episode": episode,
                "state_id": state_id,
                "choice": choice.as_array().tolist() if choice is not None else None,
                "rng": {"numpy": rng.bit_generator.state, "torch": torch.get_rng_state()},
                "config": asdict(cfg),
                "precisions": precisions,
                "trunk": cfg.trunk,
            },
        )

    started, done_at_start = time.perf_counter(), iteration
    while iteration < cfg.iterations:
        if obs is None:  # a new episode
            obs, info = env.reset(seed=heap_seed(seed, episode))
            if info["already_solved"]:
                log.info(
                    "episode %d: initial M %.3f already above the threshold: skipped",
                    episode,
                    info["score"],
                )
                episode, obs = episode + 1, None
                continue
            state_id = replay.add_state(obs["colour"], obs["height_m"])
        epsilon = epsilon_at(iteration, cfg)
        explored = bool(rng.random() < epsilon)
        if explored:
            push = BASELINES[cfg.explore].act(obs, rng)
        elif choice is not None:
            push = choice
        else:  # an episode's first state: no label has mapped it yet
            push = greedy_push(learner.q_map(obs["colour"], obs["height_m"]))
        obs, reward, terminated, truncated, info = env.step(push.as_array())
        next_id = replay.add_state(obs["colour"], obs["height_m"])
        replay.add(
            Transition(state_id, (push.direction, push.row, push.col), reward, next_id, terminated)
        )
        state_id = next_id
        # The newest transition and prioritised replayed ones.
        batch = replay.sample(max(0, cfg.replay_batch - 1), rng) if cfg.replay_batch > 1 else None
        transitions = [replay.transitions[-1]] + (batch.transitions if batch else [])
        weights = np.concatenate([[1.0], batch.weights if batch else []])
        loss, td, choice = learner.update(transitions, weights, store)
        indices = np.concatenate([[len(replay) - 1], batch.indices if batch else []]).astype(int)
        replay.update_priorities(indices, td)
        iteration += 1
        if target is not None and iteration % cfg.target_every == 0:
            target.load_state_dict(net.state_dict())
        append_jsonl(
            run_dir / ITERATIONS_LOG,
            {
                "iteration": iteration,
                "episode": episode,
                "step": env.pushes,
                "score_before": info["score_before"],
                "score_after": info["score"],
                "reward": reward,
                "epsilon": epsilon,
                "explored": explored,
                "loss": loss,
                "action": push.as_array().tolist(),
                "changed_pixels": info["changed_pixels"],
                "change": bool(info["change"]),
                "success": terminated,
            },
        )
        if terminated or truncated:
            append_jsonl(
                run_dir / EPISODES_LOG,
                {
                    "iteration": iteration,
                    "episode": episode,
                    "pushes": env.pushes,
                    "success": terminated,
                    "final_score": info["score"],
                },
            )
            episode, obs, choice = episode + 1, None, None
        progress(iteration, cfg.iterations)
        if iteration % cfg.plot_every == 0 or iteration == cfg.iterations:
            rate = (iteration - done_at_start) / max(time.perf_counter() - started, 1e-9) * 3600
            log.info(
                "iteration %d/%d, episode %d, loss %.4f, epsilon %.3f, %.0f iterations/h",
                iteration,
                cfg.iterations,
                episode,
                loss,
                epsilon,
                rate,
            )
            plot_failure_rate(
                read_jsonl(run_dir / EPISODES_LOG), FAILURE_WINDOW, run_dir / "failure_rate.png"
            )
        if iteration % cfg.checkpoint_every == 0 or iteration == cfg.iterations:
            checkpoint()
            replay.collect_garbage()
        if stop_after and iteration >= stop_after:
            break
    episodes = read_jsonl(run_dir / EPISODES_LOG)
    return {
        "iterations": iteration,
        "episodes": len(episodes),
        "successes": sum(e["success"] for e in episodes),
    }
