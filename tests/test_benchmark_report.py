"""pushdqn.report: Table I (Markdown and JSON) with the cell ceilings, the Fig. 5 / 6 curves, the
Fig. 4 strip; and the identity check of a benchmark folder.

The summary is built through `metrics.summarize` from a few hand-made records, so the table's
numbers are known: see the comments in `summary()`.
"""

from __future__ import annotations

import json

import matplotlib.image as mpimg
import numpy as np
import pytest

from common.figures import DPI
from pushdqn.metrics import summarize
from pushdqn.report import (
    PAPER_TABLE1,
    StripFrame,
    cell_caption,
    cell_slug,
    plot_curves,
    plot_strip,
    render_table_md,
    write_table,
)

MAX_PUSHES = 3


def record(policy: str, label: str, cell: str, episode: int, success: bool, recall, **kw) -> dict:
    """A benchmark record; pushes = len(recall) - 1, false negatives fall as recall rises."""
    steps = [
        {
            "push": p,
            "score": r - 0.1,
            "n_objects": 10,
            "n_true": round(10 * r),
            "n_false_neg": 10 - round(10 * r),
            "recall_85": r,
        }
        for p, r in enumerate(recall)
    ]
    task, condition = (int(x) for x in cell.removeprefix("task").split(":"))
    return {
        "policy": policy,
        "policy_label": label,
        "cell": cell,
        "task": task,
        "condition": condition,
        "episode": episode,
        "source_episode": kw.get("source_episode", episode),
        "heap": f"heap_{episode:02d}",
        "seed": episode,
        "success": success,
        "pushes": len(recall) - 1,
        "max_pushes": MAX_PUSHES,
        "steps": steps,
    }


def summary() -> dict:
    recs = [
        # heuristic, task1:2: pushes counted 2, 3 (failure), 1 -> 2.0; 2/3 success,
        # Wilson(2/3, n=3) = [20.8 %, 93.9 %]
        record("heuristic", "Heuristic", "task1:2", 0, True, [0.2, 0.5, 0.9]),
        record("heuristic", "Heuristic", "task1:2", 1, False, [0.1, 0.2, 0.2, 0.3]),
        record("heuristic", "Heuristic", "task1:2", 2, True, [0.4, 0.9]),
        # dqn (deterministic), task1:2: two copies of one success after 1 push -> 1.0, 100 %,
        # Wilson(1, n=1) = [20.7 %, 100 %]
        record("dqn", "Push-DQN (ours)", "task1:2", 0, True, [0.3, 0.9], source_episode=0),
        record("dqn", "Push-DQN (ours)", "task1:2", 1, True, [0.3, 0.9], source_episode=0),
        # random, task2:1 (a cell the paper did not run): success with 0 pushes, failure ->
        # (0 + 3) / 2 = 1.5; 50 %, Wilson(0.5, n=2) = [9.5 %, 90.5 %]
        record("random", "Random", "task2:1", 0, True, [0.9]),
        record("random", "Random", "task2:1", 1, False, [0.1, 0.1, 0.2, 0.2]),
    ]
    return summarize(recs)


def test_cell_caption_and_slug():
    assert cell_caption("task1:2") == "Task 1, Condition 2 (mask threshold 0.85, success 0.85)"
    assert cell_caption("task1:1") == "Task 1, Condition 1 (mask threshold 0.80, success 0.85)"
    assert cell_caption("task1:3") == "Task 1, Condition 3 (mask threshold 0.85, success 0.90)"
    assert cell_slug("task2:2") == "task2_cond2"
    with pytest.raises(ValueError, match="taskT:C"):
        cell_slug("t1c2")
    with pytest.raises(ValueError, match=r"C one of \[1, 2, 3\]"):
        cell_caption("task1:4")


def test_render_table_md_rows_and_numbers():
    md = render_table_md(summary())
    lines = md.splitlines()
    header = (
        "| Method | Average actions | Success % | 95 % CI | mAR@.85 | FN | Episodes (distinct) |"
    )
    assert lines.count(header) == 2
    t1 = lines.index("## Task 1, Condition 2 (mask threshold 0.85, success 0.85)")
    t2 = lines.index("## Task 2, Condition 1 (mask threshold 0.80, success 0.85)")
    assert t1 < t2
    # Final mAR@.85 and FN (carried forward to push 3): heuristic (0.9 + 0.3 + 0.9) / 3 and
    # (1 + 7 + 1) / 3; dqn 0.9 and 1; random (0.9 + 0.2) / 2 and (1 + 8) / 2.
    assert lines[t1 + 4 : t1 + 10] == [
        "| Heuristic | 2.0 | 66.7 | [20.8, 93.9] | 0.700 | 3.0 | 3 (3) |",
        "| Push-DQN (ours) | 1.0 | 100.0 | [20.7, 100.0] | 0.900 | 1.0 | 2 (1) |",
        "| Heuristic (paper) | 29.48 | 6.5 | — | — | — | — |",
        "| VPG (paper) | 29.85 | 4.9 | — | — | — | — |",
        "| Push-to-See M1 (paper) | 25.57 | 52.4 | — | — | — | — |",
        "| Push-to-See M2 (paper) | 23.50 | 75.0 | — | — | — | — |",
    ]
    # The paper ran Task 2 under Condition 2 only: the table says so for Condition 1.
    assert lines[t2 + 4 : t2 + 7] == [
        "| Random | 1.5 | 50.0 | [9.5, 90.5] | 0.550 | 4.5 | 2 (2) |",
        "",
        "The paper did not run this cell.",
    ]
    assert render_table_md(summary()) == md  # deterministic


def test_write_table_files_round_trip(tmp_path):
    out = tmp_path / "report"
    s = summary()
    write_table(s, out)
    assert sorted(p.name for p in out.iterdir()) == ["table1.json", "table1.md"]  # no temp left
    assert (out / "table1.md").read_text("utf-8") == render_table_md(s)
    payload = json.loads((out / "table1.json").read_text("utf-8"))
    assert payload["paper"] == PAPER_TABLE1
    assert list(payload["ours"]) == ["task1:2", "task2:1"]
    heur, dqn = payload["ours"]["task1:2"]
    assert (heur["policy"], heur["method"]) == ("heuristic", "Heuristic")
    assert heur["success_pct"] == pytest.approx(200 / 3)
    assert heur["success_ci95_pct"] == pytest.approx([20.77, 93.85], abs=0.01)
    assert heur["avg_pushes"] == pytest.approx(2.0)
    assert (dqn["n_episodes"], dqn["n_distinct"], dqn["success_pct"]) == (2, 1, 100.0)
    write_table(s, out)  # overwriting works
    assert json.loads((out / "table1.json").read_text("utf-8")) == payload


def _check_png(path, min_side: int = 100) -> np.ndarray:
    assert path.is_file() and path.stat().st_size > 2000
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    img = mpimg.imread(path)
    assert img.ndim == 3 and img.shape[2] in (3, 4)
    assert min(img.shape[:2]) >= min_side
    assert img[..., :3].std() > 0.01  # something was drawn
    return img


def test_plot_curves_writes_fig5_and_fig6(tmp_path):
    paths = plot_curves(summary(), tmp_path)
    assert [p.name for p in paths] == [
        "fig5_task1_cond2.png",
        "fig6_task1_cond2.png",
        "fig5_task2_cond1.png",
        "fig6_task2_cond1.png",
    ]
    for p in paths:
        _check_png(p)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in paths)


def test_plot_strip_rows_of_different_lengths(tmp_path):
    rng = np.random.default_rng(0)

    def frame(push: int) -> StripFrame:
        img = rng.integers(0, 255, size=(32, 48, 3), dtype=np.uint8)
        return StripFrame(push=push, image=img, score=0.1 * push, n_false_neg=5 - push)

    path = tmp_path / "fig4.png"
    plot_strip(
        [("Push-DQN", [frame(0), frame(1), frame(2), frame(3)]), ("Heuristic", [frame(0)])],
        path,
        "Task 1, Condition 2: qualitative",
    )
    img = _check_png(path)
    assert img.shape[1] > img.shape[0]  # four columns, two rows: wider than tall
    assert [p.name for p in tmp_path.iterdir()] == ["fig4.png"]
    with pytest.raises(ValueError, match="no rows"):
        plot_strip([], tmp_path / "empty.png", "empty")


def test_plot_strip_title_sits_on_a_tall_strip(tmp_path):
    # Seven rows (Table I's policies) are 17 inches tall: a margin that is a fraction of the
    # height left inches of white under the title. No band of white rows may be taller than the
    # gap between two rows of frames.
    frames = [
        StripFrame(push=p, image=np.full((64, 64, 3), 40, np.uint8), score=0.5, n_false_neg=1)
        for p in range(5)
    ]
    path = tmp_path / "fig4.png"
    plot_strip([(f"policy {i}", frames) for i in range(7)], path, "seven rows")
    img = _check_png(path)
    white_rows = (img[..., :3] > 0.98).all(axis=(1, 2))
    longest, run = 0, 0
    for white in white_rows:
        run = run + 1 if white else 0
        longest = max(longest, run)
    assert longest < 0.6 * DPI  # under 0.6 in


def test_strip_frame_rejects_non_rgb_uint8():
    with pytest.raises(ValueError, match="H x W x 3 uint8"):
        StripFrame(push=0, image=np.zeros((8, 8), np.uint8), score=0.0, n_false_neg=0)
    with pytest.raises(ValueError, match="H x W x 3 uint8"):
        StripFrame(push=0, image=np.zeros((8, 8, 3), np.float32), score=0.0, n_false_neg=0)


def test_the_sweep_table_and_figure_follow_the_records(tmp_path):
    recs = [
        dict(
            record("random", "Random", "task1:3", 0, False, [0.1, 0.2, 0.3, 0.35]),
            success_threshold=0.9,
        ),
        dict(record("random", "Random", "task1:3", 1, True, [0.1, 0.95]), success_threshold=0.9),
    ]
    for r in recs:  # scores rise with recall: 0.0, 0.1, 0.2, 0.25 and 0.0, 0.85
        assert r["steps"][0]["score"] == pytest.approx(0.0)
    s = summarize(recs)
    md = render_table_md(s)
    header = (
        "| Method | "
        + " | ".join(f"M > {t:.2f}" for t in (0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9))
        + " |"
    )
    assert header in md
    # episode 0 crosses 0.2 at push 3 (0.25), never 0.3; episode 1 everything below 0.85
    assert "| Random | 100.0 | 50.0 | 50.0 | 50.0 | 50.0 | 50.0 | 50.0 | 0.0 |" in md
    written = plot_curves(s, tmp_path)
    assert tmp_path / "sweep_task1_cond3.png" in written


def _ceiling(missed_by_type: dict) -> dict:
    return {
        "threshold": 0.85,
        "success": 0.9,
        "mean_M": 0.9123,
        "min_M": 0.8,
        "share_above": {"0.85": 0.75, "0.90": 0.5},
        "share_above_success": 0.5,
        "missed_by_type": missed_by_type,
        "heaps": 4,
        "layouts": 9,
    }


def test_each_cells_ceiling_is_printed_under_its_table_and_kept_in_the_json(tmp_path):
    s = summary()
    (cell,) = list(s["cells"])[:1]
    missed = {"spring_clip": {"missed": 3, "objects": 4}, "washer": {"missed": 0, "objects": 5}}
    s["ceilings"] = {cell: _ceiling(missed)}
    md = render_table_md(s)
    section = md.split(f"## {cell_caption(cell)}")[1].split("\n## ")[0]
    assert "mean M 0.912, least 0.800; 75 % above 0.85, 50 % above 0.90" in section
    assert "50 % above the success threshold" in section and "4 heaps" in section
    assert "spring_clip 3/4." in section and "washer" not in section  # only types missed
    write_table(s, tmp_path)
    assert json.loads((tmp_path / "table1.json").read_text())["ceilings"][cell]["mean_M"] == 0.9123
    s["ceilings"] = {cell: _ceiling({"washer": {"missed": 0, "objects": 5}})}
    assert "No object lying alone was missed." in render_table_md(s)
    del s["ceilings"]
    assert "M ceiling" not in render_table_md(s)  # a benchmark run with ceiling = false


def test_a_folder_without_episodes_takes_a_new_identity_and_one_with_episodes_refuses_it(
    tmp_path,
):
    from pushdqn.errors import BenchmarkError
    from pushdqn.eval_records import IDENTITY_FILE, check_identity

    check_identity(tmp_path, {"seed": 0})
    # A step before the episodes (the cell ceilings) failed; the fix changes a setting.
    check_identity(tmp_path, {"seed": 1})
    assert json.loads((tmp_path / IDENTITY_FILE).read_text()) == {"seed": 1}
    (tmp_path / "episodes").mkdir()
    check_identity(tmp_path, {"seed": 1})
    with pytest.raises(BenchmarkError, match="another benchmark"):
        check_identity(tmp_path, {"seed": 2})


def test_a_benchmark_folder_gains_policies_but_refuses_a_retrained_one(tmp_path):
    from pushdqn.errors import BenchmarkError
    from pushdqn.eval_records import IDENTITY_FILE, check_identity

    check_identity(tmp_path, {"seed": 0, "policies": {"heuristic": None, "dqn-m1": "aa"}})
    (tmp_path / "episodes").mkdir()
    # M2 trained later joins the baselines' folder; the file then names all three.
    check_identity(tmp_path, {"seed": 0, "policies": {"heuristic": None, "dqn-m2": "bb"}})
    written = json.loads((tmp_path / IDENTITY_FILE).read_text())
    assert written["policies"] == {"heuristic": None, "dqn-m1": "aa", "dqn-m2": "bb"}
    with pytest.raises(BenchmarkError, match="dqn-m1 made with another checkpoint"):
        check_identity(tmp_path, {"seed": 0, "policies": {"dqn-m1": "cc"}})
    with pytest.raises(BenchmarkError, match="different seed"):
        check_identity(tmp_path, {"seed": 1, "policies": {"dqn-m3": "dd"}})
    assert json.loads((tmp_path / IDENTITY_FILE).read_text()) == written


def test_a_folder_written_with_checkpoints_among_its_heaps_takes_a_new_dqn_policy(tmp_path):
    from pushdqn.eval_records import IDENTITY_FILE, check_identity

    heaps = {"task1/heap_00.json": "h0"}
    (tmp_path / IDENTITY_FILE).write_text(
        json.dumps({"heaps": {**heaps, "dqn:m1/last.pt": "aa"}, "policies": {"dqn-aa": "aa"}})
    )
    (tmp_path / "episodes").mkdir()
    check_identity(tmp_path, {"heaps": heaps, "policies": {"dqn-aa": "aa", "dqn-bb": "bb"}})
    assert json.loads((tmp_path / IDENTITY_FILE).read_text())["policies"] == {
        "dqn-aa": "aa",
        "dqn-bb": "bb",
    }
