"""Play a policy on a heap and look at it: a rerun recording and a before/after figure; and the
benchmark's way of looking at its episodes (a recording and the Fig. 4 strip frames).

The recording has, per push: the colour and height heightmaps with the push drawn as an arrow,
the camera depth with the scorer's masks (matched detections coloured, missed objects red) and
M, n_true and the false negatives as time series. `before_after.png` shows the first and the
last state side by side, like the paper's Fig. 1. The masks are the prediction the environment
returns in `info["prediction"]`; without one (a scorer with no masks) only the ground truth is
drawn.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rerun as rr

from common.figures import save_figure, subplots
from common.files import atomic_path
from maskrg.inference import Prediction
from maskrg.overlay import overlay_rgb
from pushdqn.actions import Policy, Push
from pushdqn.env import PushEnv
from pushdqn.report import StripFrame
from pushdqn.scene_score import SceneScore

STRIP_SIDE_PX = 256  # strip frames are downscaled to this side


@dataclass
class Snapshot:
    step: int
    depth_m: np.ndarray
    instance_ids: np.ndarray
    prediction: Prediction | None
    score: SceneScore  # SegScore; gt_ids and matches, when it has them, colour the masks

    @classmethod
    def of(cls, step: int, env: PushEnv, info: dict) -> Snapshot:
        """The state the environment just returned `info` of."""
        return cls(step, info["depth_m"], info["instance_ids"], info["prediction"], env.last_score)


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
    fig, axes = subplots(1, 2, figsize=(10, 5.4))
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
    save_figure(fig, path)


def play(
    env: PushEnv,
    policy: Policy,
    out_dir: Path,
    heap: Path | None = None,
    seed: int = 0,
    max_pushes: int | None = None,
) -> list[dict]:
    """Run one episode of `policy` (on `heap`, or a random heap from `seed`) and write
    recording.rrd, before_after.png and episode.jsonl into out_dir."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    rec = rr.RecordingStream("push-to-see-play", recording_id=f"{policy.name}-{seed}")
    rec.save(out_dir / "recording.rrd")
    obs, info = env.reset(seed=seed, options={"heap": heap} if heap else None)
    snap = Snapshot.of(0, env, info)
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
    policy.start_episode()
    for step in range(1, limit + 1):
        push = policy.act(obs, rng)
        obs, reward, terminated, truncated, info = env.step(push.as_array())
        snap = Snapshot.of(step, env, info)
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


class EpisodeRecorder:
    """Watches a benchmark episode (pushdqn.eval_episode.run_episode's on_step): a rerun
    recording at `recording`, and the strip frames after `strip_pushes` saved to `strip` (the
    last state too, when the episode ended between them). Both optional."""

    def __init__(
        self,
        env: PushEnv,
        recording: Path | None = None,
        strip: Path | None = None,
        strip_pushes: Sequence[int] = (),
    ) -> None:
        self.env, self.strip = env, strip
        self.strip_pushes = tuple(strip_pushes) if strip is not None else ()
        self.frames: list[Snapshot] = []
        self.last: Snapshot | None = None
        self.rec = None
        if recording is not None:
            recording.parent.mkdir(parents=True, exist_ok=True)
            self.rec = rr.RecordingStream("push-to-see-benchmark", recording_id=recording.stem)
            self.rec.save(recording)

    def __call__(self, push: int, obs: dict, info: dict, action: Push | None) -> None:
        if self.rec is None and not self.strip_pushes:
            return
        snap = Snapshot.of(push, self.env, info)
        if self.rec is not None:
            log_step(self.rec, self.env, obs, snap, action)
        if self.strip_pushes:
            self.last = snap
            if push in self.strip_pushes:
                self.frames.append(snap)

    def close(self) -> None:
        if self.rec is not None:
            self.rec.flush()
            self.rec.disconnect()
        if self.strip is not None and self.last is not None:  # last: set when keeping a strip
            if not self.frames or self.frames[-1].step != self.last.step:
                self.frames.append(self.last)  # the episode ended between strip pushes
            save_strip(self.strip, self.frames)


def save_strip(path: Path, snaps: list[Snapshot]) -> None:
    """The strip frames as downscaled overlays with their push, M and false negatives (.npz)."""
    import cv2

    images = []
    for snap in snaps:
        rgb = (overlay(snap) * 255).astype(np.uint8)
        images.append(cv2.resize(rgb, (STRIP_SIDE_PX, STRIP_SIDE_PX), interpolation=cv2.INTER_AREA))
    with atomic_path(path) as tmp:
        np.savez_compressed(
            tmp,
            images=np.stack(images),
            pushes=np.array([s.step for s in snaps]),
            scores=np.array([float(s.score.score) for s in snaps]),
            false_negatives=np.array([int(s.score.n_false_neg) for s in snaps]),
        )


def load_strip(path: Path) -> list[StripFrame]:
    """The frames save_strip wrote, for pushdqn.report.plot_strip."""
    with np.load(path) as z:
        return [
            StripFrame(int(p), img, float(s), int(f))
            for p, img, s, f in zip(
                z["pushes"], z["images"], z["scores"], z["false_negatives"], strict=True
            )
        ]
