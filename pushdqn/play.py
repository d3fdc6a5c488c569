"""Play a policy on a heap and look at it: a rerun recording and a before/after figure.

The recording has, per push: the colour and height heightmaps with the push drawn as an arrow,
the camera depth with the scorer's masks (matched detections coloured, missed objects red) and
M, n_true and the false negatives as time series. `before_after.png` shows the first and the
last state side by side, like the paper's Fig. 1.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import rerun as rr  # noqa: E402

from maskrg.inference import Prediction  # noqa: E402
from maskrg.overlay import overlay_rgb  # noqa: E402
from pushdqn.actions import Policy, Push  # noqa: E402
from pushdqn.env import PushEnv  # noqa: E402


@dataclass
class Snapshot:
    step: int
    depth_m: np.ndarray
    instance_ids: np.ndarray
    prediction: Prediction | None
    score: object  # SegScore (or any object with score, n_true, n_false_neg, gt_ids, matches)


def overlay(snap: Snapshot) -> np.ndarray:
    """Depth with the scorer's verdict: matched masks coloured, false negatives red."""
    score = snap.score
    gt_ids = list(getattr(score, "gt_ids", ()))
    gt_masks = (
        np.stack([snap.instance_ids == g for g in gt_ids])
        if gt_ids
        else np.zeros((0, *snap.depth_m.shape), bool)
    )
    pred = snap.prediction
    dt_masks = pred.masks if pred is not None else np.zeros((0, *snap.depth_m.shape), bool)
    scores = pred.scores if pred is not None else np.zeros(0)
    owner = np.full(len(gt_ids), -1)
    position = {g: k for k, g in enumerate(gt_ids)}
    for gt_id, d in getattr(score, "matches", ()):
        owner[position[gt_id]] = d
    return overlay_rgb(snap.depth_m, gt_masks, dt_masks, owner, scores)


def log_step(
    rec: rr.RecordingStream, env: PushEnv, obs: dict, snap: Snapshot, push: Push | None
) -> None:
    rec.set_time("push", sequence=snap.step)
    rec.log("heightmap/colour", rr.Image(obs["colour"]))
    rec.log("heightmap/height", rr.DepthImage(obs["height_m"], meter=1.0))
    if push is not None:
        trace = env.last_trace
        ws = env.workspace
        start = ws.world_to_cell(np.array(trace.start_m[0]), np.array(trace.start_m[1]))
        end = ws.world_to_cell(np.array(trace.end_m[0]), np.array(trace.end_m[1]))
        origin = [float(start[1]), float(start[0])]
        vector = [float(end[1] - start[1]), float(end[0] - start[0])]
        for path in ("heightmap/colour/push", "heightmap/height/push"):
            rec.log(path, rr.Arrows2D(origins=[origin], vectors=[vector], colors=[(255, 40, 40)]))
    rec.log("camera/segmentation", rr.Image((overlay(snap) * 255).astype(np.uint8)))
    rec.log("score/M", rr.Scalars(float(snap.score.score)))
    rec.log("score/false_negatives", rr.Scalars(float(snap.score.n_false_neg)))


def before_after(first: Snapshot, last: Snapshot, path: Path, title: str) -> None:
    fig, axes = plt.subplots(1, 2, figsize=(10, 5.4))
    for ax, snap, label in (
        (axes[0], first, "before"),
        (axes[1], last, f"after {last.step} pushes"),
    ):
        ax.imshow(overlay(snap), interpolation="nearest")
        ax.set_axis_off()
        s = snap.score
        ax.set_title(
            f"{label}: M = {s.score:.3f}, {s.n_true} found, {s.n_false_neg} missed", fontsize=10
        )
    fig.suptitle(title, fontsize=11)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


def play(
    env: PushEnv,
    policy: Policy,
    out_dir: Path,
    heap: Path | None = None,
    seed: int = 0,
    max_pushes: int | None = None,
    last_prediction=lambda: None,
) -> list[dict]:
    """Run one episode of `policy` (on `heap`, or a random heap from `seed`) and write
    recording.rrd, before_after.png and episode.jsonl into out_dir. `last_prediction` returns
    the scorer's latest Prediction (for the masks); without it only the ground truth is drawn."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    rec = rr.RecordingStream("push-to-see-play", recording_id=f"{policy.name}-{seed}")
    rec.save(out_dir / "recording.rrd")
    obs, info = env.reset(seed=seed, options={"heap": heap} if heap else None)
    snap = Snapshot(0, info["depth_m"], info["instance_ids"], last_prediction(), env.last_score)
    first = snap
    log_step(rec, env, obs, snap, None)
    records = [
        {
            "step": 0,
            "score": info["score"],
            "n_true": info["n_true"],
            "n_false_neg": info["n_false_neg"],
        }
    ]
    limit = max_pushes or env.cfg.max_pushes
    for step in range(1, limit + 1):
        push = policy.act(obs, rng)
        obs, reward, terminated, truncated, info = env.step(push.as_array())
        snap = Snapshot(
            step, info["depth_m"], info["instance_ids"], last_prediction(), env.last_score
        )
        log_step(rec, env, obs, snap, push)
        records.append(
            {
                "step": step,
                "action": push.as_array().tolist(),
                "reward": reward,
                "score": info["score"],
                "n_true": info["n_true"],
                "n_false_neg": info["n_false_neg"],
                "changed_pixels": info["changed_pixels"],
                "success": terminated,
            }
        )
        if terminated or truncated:
            break
    rec.flush()
    rec.disconnect()
    title = f"{policy.name} on {heap.name if heap else f'seed {seed}'}"
    before_after(first, snap, out_dir / "before_after.png", title)
    (out_dir / "episode.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    return records
