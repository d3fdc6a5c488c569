"""The Table I benchmark end to end on small heaps: outputs, resume, parallel workers, Push-DQN.

The environment is the real push environment (blocks, real physics and rendering) with an oracle
scorer in place of Mask-RG: an object counts as found (IoU 1) when it touches no other object
(none within ORACLE_GAP_PX), so M rises as a heap spreads out and the runs are cheap and
deterministic.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pytest
import torch

from maskrg.inference import Prediction
from maskrg.scorer import ScoredScene, segmentation_score
from pushdqn.benchmark import evaluate
from pushdqn.config import CONDITIONS
from pushdqn.errors import BenchmarkError, CheckpointError
from pushdqn.eval_config import PushDQNEvalConfig
from pushdqn.eval_plan import plan
from pushdqn.eval_policies import policy_spec
from pushdqn.heaps import heap_document, save_heap
from tests.conftest import tiny_datagen_config, untrained_maskrg_checkpoint

ORACLE_GAP_PX = 3


def _isolated(instance_ids: np.ndarray, i: int) -> bool:
    import cv2

    kernel = np.ones((2 * ORACLE_GAP_PX + 1,) * 2, np.uint8)
    around = cv2.dilate((instance_ids == i).astype(np.uint8), kernel).astype(bool)
    return not np.any((instance_ids[around] != i) & (instance_ids[around] != 0))


class OracleScorer:
    def __call__(self, depth_m, instance_ids, n_objects):
        ids = [i for i in np.unique(instance_ids) if i and _isolated(instance_ids, i)]
        masks = (
            np.stack([instance_ids == i for i in ids])
            if ids
            else np.zeros((0, *depth_m.shape), bool)
        )
        prediction = Prediction(
            np.full(len(ids), 0.99, np.float32), np.zeros((len(ids), 4), np.float32), masks
        )
        score = segmentation_score(prediction, instance_ids, n_objects, 0.5, 0.5)
        return ScoredScene(score, prediction)


@dataclass(frozen=True)
class OracleFactory:
    """Picklable, so worker processes can build it too. `fail_after_steps` > 0 raises in the
    step after that many (a stand-in for a kill in the middle of an evaluation)."""

    objects_dir: Path
    max_pushes: int
    fail_after_steps: int = 0
    unstable: bool = False  # fail with a SimulationError (an unstable push) instead

    def __call__(self, object_set: str, condition: int):
        from datagen.objects import load_assets
        from pushdqn.env import EnvConfig, PushEnv

        env_cfg = EnvConfig(max_pushes=self.max_pushes, success_threshold=CONDITIONS[condition][1])
        env = PushEnv(
            load_assets(self.objects_dir),
            tiny_datagen_config(image_size=128),
            OracleScorer(),
            env_cfg,
        )
        if self.fail_after_steps:
            step, budget = env.step, [self.fail_after_steps]

            def failing_step(action):
                if budget[0] == 0:
                    if self.unstable:
                        from datagen.errors import SimulationError

                        raise SimulationError("simulated blow-up: non-finite state")
                    raise KeyboardInterrupt("simulated kill")
                budget[0] -= 1
                return step(action)

            env.step = failing_step
        return env


@pytest.fixture(scope="module")
def heaps_dir(tmp_path_factory, frozen_blocks_run, frozen_blocks_assets) -> Path:
    """Two 6-block heaps per task, saved as benchmark heap files."""
    from pushdqn.env import EnvConfig, PushEnv

    root = tmp_path_factory.mktemp("heaps")
    env = PushEnv(
        frozen_blocks_assets, tiny_datagen_config(image_size=128), OracleScorer(), EnvConfig(6, 6)
    )
    try:
        for task in (1, 2):
            for k in range(2):
                env.reset(seed=10 * task + k)
                doc = heap_document(env.scene, env.data, env.active, task=task, object_set="blocks")
                save_heap(root / f"task{task}" / f"heap_{k:02d}.json", doc)
    finally:
        env.close()
    return root


def _cfg(heaps_dir: Path, **changes) -> PushDQNEvalConfig:
    base = dict(
        policies=("heuristic", "random"),
        cells=("task1:2", "task2:1"),
        episodes=3,
        heaps_dir=str(heaps_dir),
        max_pushes=3,
        strip_pushes=(0, 2),
        recordings=1,
        workers=1,
    )
    base.update(changes)
    return PushDQNEvalConfig(**base)


def _run(cfg, factory, out, seed=0, ceilings=None):
    import logging

    policies = [policy_spec(p) for p in cfg.policies]
    log = logging.getLogger("test")
    return evaluate(cfg, policies, factory, out, seed, log, ceilings=ceilings)


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory, heaps_dir, frozen_blocks_run) -> Path:
    out = tmp_path_factory.mktemp("uninterrupted")
    _run(_cfg(heaps_dir), OracleFactory(frozen_blocks_run, 3), out)
    return out


def test_an_evaluation_writes_every_output(uninterrupted):
    out = uninterrupted
    for name in (
        "episodes.jsonl",
        "summary.json",
        "table1.md",
        "table1.json",
        "fig5_task1_cond2.png",
        "fig6_task1_cond2.png",
        "fig5_task2_cond1.png",
        "fig6_task2_cond1.png",
        "sweep_task1_cond2.png",
        "sweep_task2_cond1.png",
        "fig4_strip.png",
        "strips/heuristic.npz",
        "strips/random.npz",
        "recordings/heuristic_ep000.rrd",
        "recordings/random_ep000.rrd",
    ):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    records = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    assert len(records) == 2 * 2 * 3  # policies x cells x episodes
    for r in records:
        assert len(r["steps"]) == r["pushes"] + 1 <= 4
        assert r["success"] or r["pushes"] == 3
        assert r["heap"] == f"heap_{r['episode'] % 2:02d}"
    summary = json.loads((out / "summary.json").read_text())
    cell = summary["cells"]["task1:2"]["heuristic"]
    assert cell["n_episodes"] == cell["n_distinct"] == 3
    assert "| Heuristic (highest point) |" in (out / "table1.md").read_text()


def test_episodes_are_reproducible_from_their_seed(
    uninterrupted, heaps_dir, frozen_blocks_run, tmp_path
):
    _run(
        _cfg(heaps_dir, policies=("random",), cells=("task1:2",)),
        OracleFactory(frozen_blocks_run, 3),
        tmp_path,
    )
    again = (tmp_path / "episodes" / "random" / "task1_cond2" / "ep001.json").read_text()
    first = (uninterrupted / "episodes" / "random" / "task1_cond2" / "ep001.json").read_text()
    strip = lambda text: {k: v for k, v in json.loads(text).items() if k != "seconds"}  # noqa: E731
    assert strip(again) == strip(first)


def test_an_interrupted_evaluation_resumes_to_the_same_table(
    uninterrupted, heaps_dir, frozen_blocks_run, tmp_path
):
    cfg = _cfg(heaps_dir)
    with pytest.raises(KeyboardInterrupt):
        _run(cfg, OracleFactory(frozen_blocks_run, 3, fail_after_steps=5), tmp_path)
    done = list((tmp_path / "episodes").rglob("ep*.json"))
    assert 0 < len(done) < 12 and not (tmp_path / "table1.md").exists()
    _run(cfg, OracleFactory(frozen_blocks_run, 3), tmp_path)
    assert (tmp_path / "table1.md").read_text() == (uninterrupted / "table1.md").read_text()
    assert json.loads((tmp_path / "summary.json").read_text()) == json.loads(
        (uninterrupted / "summary.json").read_text()
    )


def test_a_half_written_record_is_run_again(uninterrupted, heaps_dir, frozen_blocks_run, tmp_path):
    import shutil

    out = tmp_path / "copy"
    shutil.copytree(uninterrupted, out)
    broken = out / "episodes" / "random" / "task2_cond1" / "ep001.json"
    broken.write_text('{"policy": "random", "ce')  # a write cut short
    (out / "table1.md").unlink()
    _run(_cfg(heaps_dir), OracleFactory(frozen_blocks_run, 3), out)
    assert json.loads(broken.read_text())["episode"] == 1
    assert (out / "table1.md").read_text() == (uninterrupted / "table1.md").read_text()


def test_resuming_into_another_benchmarks_folder_is_refused(
    uninterrupted, heaps_dir, frozen_blocks_run
):
    measured = []
    with pytest.raises(BenchmarkError, match="different seed"):
        factory = OracleFactory(frozen_blocks_run, 3)
        _run(_cfg(heaps_dir), factory, uninterrupted, seed=1, ceilings=lambda: measured.append(1))
    assert measured == []  # refused before the cell ceilings' layouts are made


def test_an_unstable_push_fails_the_episode_and_the_benchmark_goes_on(
    heaps_dir, frozen_blocks_run, tmp_path
):
    cfg = _cfg(heaps_dir, policies=("heuristic",), cells=("task1:2",), episodes=2)
    _run(cfg, OracleFactory(frozen_blocks_run, 3, fail_after_steps=1, unstable=True), tmp_path)
    first = json.loads((tmp_path / "episodes/heuristic/task1_cond2/ep000.json").read_text())
    assert first["error"] and "non-finite" in first["error"]
    assert not first["success"] and first["pushes"] == 1  # the push before the blow-up
    assert (tmp_path / "table1.md").is_file()


def test_recall_at_085_counts_matches_above_the_iou_over_all_objects():
    from types import SimpleNamespace

    from pushdqn.metrics import recall_at

    # Matched at the condition's IoU (0.80 in Condition 1): only the 0.90 match counts at 0.85.
    assert recall_at(SimpleNamespace(n_objects=4, ious=(0.82, 0.90, 0.0))) == 0.25


def test_parallel_workers_give_the_serial_result(
    uninterrupted, heaps_dir, frozen_blocks_run, tmp_path
):
    _run(_cfg(heaps_dir, workers=2), OracleFactory(frozen_blocks_run, 3), tmp_path)
    assert json.loads((tmp_path / "summary.json").read_text()) == json.loads(
        (uninterrupted / "summary.json").read_text()
    )


def _episode(out: Path, slug: str, episode: int) -> dict:
    path = out / "episodes" / slug / "task1_cond2" / f"ep{episode:03d}.json"
    return {k: v for k, v in json.loads(path.read_text()).items() if k not in ("seconds", "seed")}


def test_a_dqn_checkpoint_is_labelled_with_the_condition_it_was_trained_at(tmp_path):
    from pushdqn.checkpoint import save_checkpoint
    from pushdqn.policy import PushQNet

    ckpt = tmp_path / "m2run" / "checkpoints" / "last.pt"
    state = {"net": PushQNet("light").state_dict(), "trunk": "light", "iteration": 10_000}
    save_checkpoint(ckpt, {**state, "config": {"condition": 3}})
    assert policy_spec(f"dqn:{ckpt}").label == "Push-DQN (Condition 3, 10,000 it., m2run)"
    # The stage's own run (policy "dqn") is labelled the same way, without the folder.
    assert policy_spec("dqn", ckpt).label == "Push-DQN (Condition 3, 10,000 it.)"


def test_a_deterministic_dqn_policy_runs_once_per_heap(heaps_dir, frozen_blocks_run, tmp_path):
    import torch

    from pushdqn.checkpoint import save_checkpoint
    from pushdqn.policy import PushQNet

    torch.manual_seed(0)
    ckpt = tmp_path / "run" / "checkpoints" / "last.pt"
    save_checkpoint(ckpt, {"net": PushQNet("light").state_dict(), "trunk": "light", "iteration": 0})
    cfg = _cfg(heaps_dir, policies=(f"dqn:{ckpt}",), cells=("task1:2",), episodes=5, max_pushes=2)
    (spec,) = [policy_spec(p) for p in cfg.policies]
    assert spec.label == "Push-DQN (0 it., run)"  # no config saved: no condition to name
    jobs, copies = plan(cfg, [spec], 0)
    assert [j.episode for j in jobs] == [0, 1] and len(copies) == 5
    summary = _run(cfg, OracleFactory(frozen_blocks_run, 2), tmp_path / "eval")
    (cell,) = summary["cells"]["task1:2"].values()
    assert cell["n_episodes"] == 5 and cell["n_distinct"] == 2
    records = [
        json.loads(x) for x in (tmp_path / "eval" / "episodes.jsonl").read_text().splitlines()
    ]
    assert [r["source_episode"] for r in records] == [0, 1, 0, 1, 0]
    for step in records[0]["steps"][1:]:  # greedy pushes of the Q-map, in range
        direction, row, col = step["action"]
        assert 0 <= direction < 16 and 0 <= row < 224 and 0 <= col < 224

    # What the copies stand for: run every episode, and the same heap gives the same episode
    # (the seeds differ; a greedy policy does not use them).
    again = tmp_path / "again"
    summary = _run(
        replace(cfg, episodes=4, dedupe_deterministic=False),
        OracleFactory(frozen_blocks_run, 2),
        again,
    )
    assert len(list((again / "episodes").rglob("ep*.json"))) == 4
    for a, b in ((0, 2), (1, 3)):
        first, second = _episode(again, spec.slug, a), _episode(again, spec.slug, b)
        assert first["steps"] == second["steps"] and first["heap"] == second["heap"]
    assert _episode(again, spec.slug, 0)["steps"] == records[0]["steps"]
    (cell,) = summary["cells"]["task1:2"].values()
    assert cell["n_distinct"] == 2  # one sample per heap, run once or four times


def test_bad_policies_and_missing_heaps_are_explained(tmp_path):
    with pytest.raises(BenchmarkError, match="unknown policy 'greedy'"):
        policy_spec("greedy")
    with pytest.raises(BenchmarkError, match="needs a trained Q-network"):
        policy_spec("dqn")
    with pytest.raises(CheckpointError, match="no Q-network checkpoint"):
        policy_spec(f"dqn:{tmp_path / 'none.pt'}")
    import torch

    torch.save({"model": {}, "format": "maskrg-checkpoint/1"}, tmp_path / "maskrg.pt")
    with pytest.raises(CheckpointError, match="not a train-pushdqn checkpoint"):
        policy_spec(f"dqn:{tmp_path / 'maskrg.pt'}")
    cfg = replace(_cfg(tmp_path), heaps_dir=str(tmp_path / "nowhere"))
    with pytest.raises(BenchmarkError, match="make_benchmark_heaps"):
        plan(cfg, [policy_spec("heuristic")], 0)
    with pytest.raises(ValueError, match="taskT:C"):
        PushDQNEvalConfig(cells=("task1:4",))


def test_the_cli_refuses_an_unknown_policy_before_building_anything(tmp_path, capsys):
    from pipelines import cli

    sets = ["--set", f"run_root={tmp_path / 'runs'}", "--set", f"cache_root={tmp_path / 'c'}"]
    argv = ["eval-pushdqn", "--policy", "greedy", "--checkpoint", str(tmp_path / "m.pt"), *sets]
    assert cli.main([*argv, "--preset", "smoke"]) == cli.EXIT_EXPECTED_ERROR
    assert "unknown policy 'greedy'" in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()


def test_the_cli_leaves_out_the_stages_own_networks_by_default(tmp_path, capsys):
    from pipelines import cli

    sets = ["--set", f"run_root={tmp_path / 'runs'}", "--set", f"cache_root={tmp_path / 'c'}"]
    policies = ["--set", 'pushdqn_eval.policies=["dqn", "dqn-no-repeat"]']
    argv = ["eval-pushdqn", "--checkpoint", str(tmp_path / "m.pt"), *sets, *policies]
    assert cli.main([*argv, "--preset", "smoke"]) == cli.EXIT_EXPECTED_ERROR
    assert "no policy to evaluate" in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()


@pytest.mark.slow
def test_smoke_benchmark_chain_from_empty_runs(tmp_path):
    from pipelines import cli

    sets = ["--set", f"run_root={tmp_path / 'runs'}", "--set", f"cache_root={tmp_path / 'cache'}"]
    assert cli.main(["run", "eval-pushdqn", "--preset", "smoke", *sets]) == 0
    (run_dir,) = (tmp_path / "runs" / "eval-pushdqn").iterdir()
    for name in ("table1.md", "table1.json", "summary.json", "episodes.jsonl", "fig4_strip.png"):
        assert (run_dir / name).is_file(), name
    for cell in ("task1_cond1", "task1_cond2", "task1_cond3", "task2_cond2"):
        assert (run_dir / f"fig5_{cell}.png").is_file() and (run_dir / f"fig6_{cell}.png").is_file()
    records = (run_dir / "episodes.jsonl").read_text().splitlines()
    assert len(records) == 3 * 4 * 2  # policies x cells x episodes
    assert "Push-DQN" in (run_dir / "table1.md").read_text()


def test_the_cli_evaluates_a_policy_with_a_real_scorer_and_resumes(heaps_dir, tmp_path):
    from pipelines import cli

    ckpt = untrained_maskrg_checkpoint(tmp_path / "maskrg.pt")
    argv = [
        "eval-pushdqn",
        "--policy",
        "random",
        "--checkpoint",
        str(ckpt),
        "--out",
        str(tmp_path / "out"),
        "--preset",
        "smoke",
        *("--set", f"run_root={tmp_path / 'runs'}", "--set", f"cache_root={tmp_path / 'cache'}"),
        *(
            "--set",
            f"pushdqn_eval.heaps_dir={heaps_dir}",
            "--set",
            'pushdqn_eval.cells=["task2:3"]',
        ),
        *("--set", "pushdqn_eval.episodes=2", "--set", "pushdqn_eval.max_pushes=2"),
        *("--set", "pushdqn_eval.workers=1", "--set", "pushdqn_eval.strip_pushes=[0, 2]"),
    ]
    assert cli.main(argv) == 0
    # The given scorer is used as it is: no dataset is made, no Mask-RG trained for it.
    assert {p.name for p in (tmp_path / "runs").iterdir()} == {"objects"}
    out = tmp_path / "out"
    identity = json.loads((out / "benchmark.json").read_text())
    assert identity["policies"] == {"random": None} and len(identity["scorer_sha256"]) == 64
    table = (out / "table1.md").read_text()
    assert "## Task 2, Condition 3 (mask threshold 0.85, success 0.90)" in table
    assert "| Random |" in table and (out / "fig4_strip.png").is_file()
    # The cell's M ceiling: the task's own heaps laid out apart, scored at its thresholds.
    assert "M ceiling (the best a policy can hope for with this scorer, estimated)" in table
    ceiling = json.loads((out / "summary.json").read_text())["ceilings"]["task2:3"]
    assert ceiling["heaps"] == 2 and ceiling["threshold"] == CONDITIONS[3][0]
    (layouts,) = (out / "ceiling").glob("task2-*px-*/dataset")
    native_px = torch.load(ckpt, weights_only=False)["native_size"]
    camera = json.loads((layouts / "dataset.json").read_text())["camera"]
    assert camera["width"] == camera["height"] == native_px  # the episodes' camera
    laid_out = sorted(
        o["body"] for f in (layouts / "scenes").glob("*.json") for o in _scene_objects(f)
    )
    in_heaps = sorted(
        o["body"]
        for f in (heaps_dir / "task2").glob("heap_*.json")
        for o in json.loads(f.read_text())["objects"]
    )
    assert laid_out == in_heaps
    made = {f.name: f.stat().st_mtime_ns for f in (layouts / "depth").iterdir()}
    first = (out / "episodes.jsonl").read_text()
    assert cli.main(argv) == 0  # everything on disk: nothing reruns, the same records
    assert (out / "episodes.jsonl").read_text() == first
    assert {f.name: f.stat().st_mtime_ns for f in (layouts / "depth").iterdir()} == made
    assert cli.main([*argv, "--set", "seed=5"]) == cli.EXIT_EXPECTED_ERROR  # another benchmark
    # A policy added later runs only its own episodes; random's stay as they were.
    random_made = {f: f.stat().st_mtime_ns for f in (out / "episodes" / "random").rglob("*.json")}
    assert cli.main([*argv, "--policy", "heuristic"]) == 0
    assert {f: f.stat().st_mtime_ns for f in (out / "episodes" / "random").rglob("*.json")} == (
        random_made
    )
    assert len(list((out / "episodes" / "heuristic").rglob("*.json"))) == 2
    assert "| Heuristic (highest point) |" in (out / "table1.md").read_text()


def _scene_objects(scene_file: Path) -> list[dict]:
    return json.loads(scene_file.read_text())["objects"]


def test_play_builds_its_scorer_as_the_benchmark_does(heaps_dir, tmp_path, monkeypatch):
    # `pipelines play` builds its environment with the benchmark's builder: the scorer keeps the
    # proposals and device of [pushdqn_eval] (not the checkpoint's own 50 here) and the camera
    # renders at the scorer's training size.
    import pushdqn.play
    from pipelines import cli

    seen = {}

    def fake_play(env, policy, out_dir, heap, seed, max_pushes):
        obs, info = env.reset(options={"heap": heap})
        seen["env"], seen["prediction"] = env, info["prediction"]
        row = {"score": info["score"], "n_false_neg": info["n_false_neg"]}
        return [row]

    monkeypatch.setattr(pushdqn.play, "play", fake_play)
    ckpt = untrained_maskrg_checkpoint(tmp_path / "maskrg.pt")
    argv = [
        "play",
        *("--checkpoint", str(ckpt), "--heap", str(heaps_dir / "task2" / "heap_00.json")),
        *("--preset", "smoke", "--out", str(tmp_path / "play")),
        *("--set", f"run_root={tmp_path / 'runs'}", "--set", f"cache_root={tmp_path / 'cache'}"),
        *("--set", "pushdqn_eval.scorer_proposals=123", "--set", "pushdqn_eval.device=cpu"),
    ]
    assert cli.main(argv) == 0
    scorer = seen["env"].score_fn
    assert scorer.model.rpn._pre_nms_top_n["testing"] == 123
    assert scorer.model.rpn._post_nms_top_n["testing"] == 123
    assert str(scorer.device) == "cpu"
    assert seen["env"].scene.camera.width == int(scorer.meta["native_size"]) == 64
    assert isinstance(seen["prediction"], Prediction)  # the masks to draw travel in info
