"""pushdqn.metrics: Wilson intervals, carry-forward and the per-(policy, cell) summary.

The expected numbers are worked out by hand in the comments, so a wrong formula fails.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from pushdqn.metrics import carried_forward, summarize, summarize_cell, wilson_interval

Z = 1.959963984540054


def record(
    episode: int,
    success: bool,
    recall: list[float],
    fn: list[int],
    score: list[float] | None = None,
    *,
    policy: str = "heuristic",
    cell: str = "task1:2",
    max_pushes: int = 3,
    source_episode: int | None = None,
) -> dict:
    """A benchmark record in the runner's schema; pushes = len(recall) - 1."""
    score = score if score is not None else [0.0] * len(recall)
    steps = []
    for p, (r, f, s) in enumerate(zip(recall, fn, score, strict=True)):
        step = {"push": p, "score": s, "n_objects": 10, "n_true": 10 - f, "n_false_neg": f}
        step["recall_85"] = r
        if p:
            step.update(action=[0, 10, 10], reward=0.5, changed_pixels=300)
        steps.append(step)
    task, condition = (int(x) for x in cell.removeprefix("task").split(":"))
    return {
        "policy": policy,
        "policy_label": policy.capitalize(),
        "cell": cell,
        "task": task,
        "condition": condition,
        "episode": episode,
        "source_episode": episode if source_episode is None else source_episode,
        "heap": f"heap_{episode:02d}",
        "seed": 1000 + episode,
        "success": success,
        "pushes": len(recall) - 1,
        "max_pushes": max_pushes,
        "steps": steps,
    }


def heuristic_records() -> list[dict]:
    return [
        # success after 1 push
        record(0, True, [0.2, 0.6], [4, 2], [0.1, 0.9]),
        # failure using the whole budget of 3
        record(1, False, [0.0, 0.1, 0.2, 0.3], [6, 5, 4, 4], [-0.1, 0.0, 0.2, 0.3]),
        # success with no push: the initial heap is already above the threshold
        record(2, True, [0.8], [1], [0.9]),
        # failure that ended early (2 pushes): still counts max_pushes = 3
        record(3, False, [0.1, 0.2, 0.4], [5, 5, 3], [0.0, 0.1, 0.2]),
    ]


# --- wilson_interval ---------------------------------------------------------------------------


def test_wilson_known_values():
    # p = 0.5, n = 10: centre 0.5, half = z sqrt(0.025 + z^2/400) / (1 + z^2/10) = 0.2634
    assert wilson_interval(0.5, 10) == pytest.approx((0.2366, 0.7634), abs=1e-4)
    # p = 0: upper = (z^2/20 + z sqrt(z^2/400)) / (1 + z^2/10) = 2 (z^2/20) / 1.38415 = 0.2775
    assert wilson_interval(0.0, 10) == pytest.approx((0.0, 0.2775), abs=1e-4)
    assert wilson_interval(1.0, 10) == pytest.approx((0.7225, 1.0), abs=1e-4)
    # p = 0.5, n = 4: half = z sqrt(0.0625 + z^2/64) / (1 + z^2/4) = 0.3500
    assert wilson_interval(0.5, 4) == pytest.approx((0.1500, 0.8500), abs=1e-4)


def test_wilson_bounds_stay_in_unit_interval():
    lo, hi = wilson_interval(0.0, 3)
    assert lo == 0.0 and 0.0 < hi < 1.0
    lo, hi = wilson_interval(1.0, 3)
    assert hi == 1.0 and 0.0 < lo < 1.0


def test_wilson_no_samples_and_bad_p():
    assert wilson_interval(0.3, 0) == (0.0, 1.0)
    with pytest.raises(ValueError, match="p_hat"):
        wilson_interval(1.5, 10)


# --- carried_forward ---------------------------------------------------------------------------


def test_carried_forward_after_success_at_push_2():
    out = carried_forward([0.2, 0.5, 0.9], 5)
    np.testing.assert_allclose(out, [0.2, 0.5, 0.9, 0.9, 0.9, 0.9])
    assert out.shape == (6,)


def test_carried_forward_full_and_zero_push_episodes():
    np.testing.assert_allclose(carried_forward([1, 2, 3], 2), [1, 2, 3])
    np.testing.assert_allclose(carried_forward([7], 3), [7, 7, 7, 7])


def test_carried_forward_errors():
    with pytest.raises(ValueError, match="no values"):
        carried_forward([], 5)
    with pytest.raises(ValueError, match="at most 5 pushes"):
        carried_forward([0.0] * 7, 5)


# --- summarize_cell ----------------------------------------------------------------------------


def test_summarize_cell_by_hand():
    s = summarize_cell(heuristic_records())
    assert s["policy_label"] == "Heuristic"
    assert s["max_pushes"] == 3
    assert (s["n_episodes"], s["n_distinct"], s["successes"]) == (4, 4, 2)
    assert s["success_rate"] == 0.5
    assert s["success_ci95"] == pytest.approx([0.1500, 0.8500], abs=1e-4)
    # pushes counted [1, 3, 0, 3]: mean 1.75; sample sd sqrt(6.75 / 3) = 1.5; half z 1.5 / 2
    assert s["avg_pushes"] == pytest.approx(1.75)
    # 1.75 + 1.47 = 3.22 is past the 3-push budget: the interval stops at 3.
    assert s["avg_pushes_ci95"] == pytest.approx([1.75 - Z * 0.75, 3.0])
    assert s["avg_pushes_ci95"][0] == pytest.approx(0.28, abs=1e-3)

    # carried forward: [.2 .6 .6 .6], [0 .1 .2 .3], [.8 .8 .8 .8], [.1 .2 .4 .4]
    assert s["mar85"]["mean"] == pytest.approx([0.275, 0.425, 0.5, 0.525])
    # [4 2 2 2], [6 5 4 4], [1 1 1 1], [5 5 3 3]
    assert s["false_negatives"]["mean"] == pytest.approx([4.0, 3.25, 2.5, 2.5])
    # push 0 false negatives 4, 6, 1, 5: deviations 0, 2, -3, 1 -> sd sqrt(14 / 3)
    half = Z * np.sqrt(14 / 3) / 2
    assert s["false_negatives"]["ci95"][0] == pytest.approx([4 - half, 4 + half])
    # scores [.1 .9 .9 .9], [-.1 0 .2 .3], [.9 .9 .9 .9], [0 .1 .2 .2]
    assert s["score"]["mean"] == pytest.approx([0.225, 0.475, 0.55, 0.575])
    for curve in ("mar85", "false_negatives", "score"):
        assert len(s[curve]["mean"]) == len(s[curve]["ci95"]) == 4


def test_deterministic_copies_widen_the_intervals():
    """A deterministic policy: episodes 0-1 copy episode 0 (heap A, success in 2 pushes) and
    episodes 2-3 copy episode 2 (heap B, failure). Four records but two independent samples."""
    copies = [
        record(0, True, [0.1, 0.5, 0.9], [5, 3, 1], policy="dqn", source_episode=0),
        record(1, True, [0.1, 0.5, 0.9], [5, 3, 1], policy="dqn", source_episode=0),
        record(2, False, [0.0, 0.1, 0.1, 0.2], [6, 6, 5, 5], policy="dqn", source_episode=2),
        record(3, False, [0.0, 0.1, 0.1, 0.2], [6, 6, 5, 5], policy="dqn", source_episode=2),
    ]
    s = summarize_cell(copies)
    assert (s["n_episodes"], s["n_distinct"], s["successes"]) == (4, 2, 2)
    # Wilson at p = 0.5 with n = 2, not 4: half = z sqrt(0.125 + z^2/16) / (1 + z^2/2) = 0.4055
    assert s["success_ci95"] == pytest.approx([0.0945, 0.9055], abs=1e-4)
    # pushes [2, 2, 3, 3]: mean 2.5; the two samples' means 2 and 3 have sd sqrt(0.5), so the
    # standard error is sqrt(0.5) / sqrt(2) = 0.5
    half = Z * 0.5
    assert s["avg_pushes"] == pytest.approx(2.5)
    assert s["avg_pushes_ci95"] == pytest.approx([2.5 - half, 3.0])  # clipped at the budget

    # The same outcomes as four independent episodes: narrower intervals.
    independent = summarize_cell([dict(r, source_episode=r["episode"]) for r in copies])
    assert independent["n_distinct"] == 4
    assert independent["success_ci95"] == pytest.approx([0.1500, 0.8500], abs=1e-4)
    lo_c, lo_i = s["avg_pushes_ci95"][0], independent["avg_pushes_ci95"][0]
    # independent: sd sqrt(1/3) over 4 -> half Z sqrt(1/3) / 2, sqrt(3) times narrower
    assert 2.5 - lo_i == pytest.approx(Z * np.sqrt(1 / 3) / 2)
    assert 2.5 - lo_c == pytest.approx(np.sqrt(3) * (2.5 - lo_i))


def test_a_deterministic_policy_is_one_sample_per_heap_even_when_rerun():
    """dedupe_deterministic = false: the same deterministic episode run on each of its heap's
    episodes is still one sample per heap."""
    success = record(0, True, [0.1, 0.9], [5, 1], policy="dqn")
    failure = record(1, False, [0.1] * 4, [5] * 4, policy="dqn")
    rerun = [
        dict(success if e % 2 == 0 else failure, episode=e, source_episode=e)
        | {"heap": f"heap_{e % 2:02d}", "deterministic": True}
        for e in range(4)
    ]
    s = summarize_cell(rerun)
    assert (s["n_episodes"], s["n_distinct"]) == (4, 2)
    assert s["success_ci95"] == pytest.approx([0.0945, 0.9055], abs=1e-4)


def test_single_distinct_episode_has_point_intervals():
    recs = [record(e, True, [0.3, 0.9], [2, 0], policy="dqn", source_episode=0) for e in range(3)]
    s = summarize_cell(recs)
    assert (s["n_episodes"], s["n_distinct"]) == (3, 1)
    assert s["avg_pushes_ci95"] == [1.0, 1.0]
    np.testing.assert_allclose(s["mar85"]["ci95"], [[0.3, 0.3], [0.9, 0.9], [0.9, 0.9], [0.9, 0.9]])
    # Wilson at p = 1, n = 1: lower = 1 / (1 + z^2) = 0.2065
    assert s["success_ci95"] == pytest.approx([0.2065, 1.0], abs=1e-4)


@pytest.mark.parametrize(
    "change, key",
    [
        ({"policy": "random"}, "policy"),
        ({"cell": "task1:3"}, "cell"),
        ({"max_pushes": 30}, "max_pushes"),
    ],
)
def test_summarize_cell_rejects_mixed_records(change, key):
    recs = heuristic_records()
    recs[2] = dict(recs[2], **change)
    with pytest.raises(ValueError, match=f"share '{key}'"):
        summarize_cell(recs)


def test_summarize_cell_rejects_empty_and_inconsistent_steps():
    with pytest.raises(ValueError, match="no records"):
        summarize_cell([])
    recs = heuristic_records()
    recs[0] = dict(recs[0], pushes=2)  # 2 steps recorded
    with pytest.raises(ValueError, match="2 steps for 2 pushes"):
        summarize_cell(recs)
    too_long = record(0, False, [0.1] * 5, [3] * 5)  # 4 pushes with max_pushes 3
    with pytest.raises(ValueError, match="at most 3 pushes"):
        summarize_cell([too_long])


# --- summarize ---------------------------------------------------------------------------------


def test_summarize_groups_in_first_seen_order_and_is_json():
    recs = [
        record(0, True, [0.5, 0.9], [2, 0], policy="random", cell="task2:2"),
        *heuristic_records(),
        record(1, False, [0.1, 0.1, 0.1, 0.1], [4, 4, 4, 4], policy="random", cell="task2:2"),
        record(0, True, [0.9], [0], policy="dqn", cell="task2:2"),
    ]
    summary = summarize(recs)
    assert list(summary["cells"]) == ["task2:2", "task1:2"]
    assert list(summary["cells"]["task2:2"]) == ["random", "dqn"]
    assert list(summary["cells"]["task1:2"]) == ["heuristic"]
    random = summary["cells"]["task2:2"]["random"]
    assert (random["n_episodes"], random["successes"], random["avg_pushes"]) == (2, 1, 2.0)
    assert summary["cells"]["task1:2"]["heuristic"] == summarize_cell(heuristic_records())
    assert json.loads(json.dumps(summary)) == summary
    assert summarize([]) == {"cells": {}}


def test_threshold_sweep_stops_each_episode_at_its_first_crossing():
    recs = [
        record(0, True, [0.1] * 3, [5] * 3, [0.1, 0.5, 0.9]),
        record(1, False, [0.1] * 4, [5] * 4, [0.1, 0.3, 0.45, 0.6]),
        record(2, False, [0.1] * 4, [5] * 4, [0.25] * 4),
    ]
    s = summarize_cell([dict(r, success_threshold=0.85) for r in recs])
    sweep = {row["threshold"]: row for row in s["sweep"]}
    assert list(sweep) == [0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.85]
    # first pushes above the threshold (None: never, counted as the 3-push budget)
    expected = {
        0.2: ([1, 1, 0], 3),
        0.3: ([1, 2, None], 2),  # 0.3 is not above 0.3
        0.4: ([1, 2, None], 2),
        0.5: ([2, 3, None], 2),
        0.6: ([2, None, None], 1),
        0.8: ([2, None, None], 1),
        0.85: ([2, None, None], 1),
    }
    for threshold, (firsts, successes) in expected.items():
        pushes = [3 if f is None else f for f in firsts]
        assert sweep[threshold]["success_rate"] == pytest.approx(successes / 3), threshold
        assert sweep[threshold]["avg_pushes"] == pytest.approx(sum(pushes) / 3), threshold
    # The condition's own threshold repeats the table's figures.
    assert sweep[0.85]["success_rate"] == s["success_rate"]
    assert sweep[0.85]["avg_pushes"] == pytest.approx(s["avg_pushes"])
    assert s["success_threshold"] == 0.85
    assert s["final_score_mean"] == pytest.approx((0.9 + 0.6 + 0.25) / 3)
