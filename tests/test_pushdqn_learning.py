"""The learning summary of a Push-DQN run, on hand-made logs."""

from __future__ import annotations

import numpy as np
import pytest

from pushdqn.learning import learning_summary, plot_learning, training_time


def _it(i: int, explored: bool, reward: float, before: float, after: float, ep: int = 0) -> dict:
    return {
        "iteration": i,
        "episode": ep,
        "explored": explored,
        "reward": reward,
        "score_before": before,
        "score_after": after,
        "epsilon": 0.5,
        "loss": 0.1 * i,
    }


def logs():
    iterations = [
        _it(1, False, -0.5, 0.0, 0.0),  # greedy into empty space
        _it(2, True, 1.0, 0.0, 0.1),  # explored, M up 0.1
        _it(3, False, 0.25, 0.1, 0.15),  # greedy, M up 0.05
        _it(4, False, -0.5, 0.15, 0.15, ep=1),  # window 2: greedy into empty space
        _it(5, True, -0.25, 0.15, 0.10, ep=1),  # explored, M down 0.05
    ]
    episodes = [
        {"iteration": 3, "episode": 0, "pushes": 3, "success": True},
        {"iteration": 5, "episode": 1, "pushes": 2, "success": False},
    ]
    return iterations, episodes


def test_windows_split_greedy_and_explored_pushes():
    s = learning_summary(*logs(), window=3)
    assert (s["iterations"], s["episodes"], len(s["windows"])) == (5, 2, 2)
    first, second = s["windows"]
    assert first["iterations"] == [1, 3] and second["iterations"] == [4, 5]
    assert first["greedy"] == {
        "pushes": 2,
        "no_change_rate": 0.5,
        "mean_reward": pytest.approx(-0.125),
        "mean_delta_m": pytest.approx(0.025),
    }
    assert first["explored"]["pushes"] == 1 and first["explored"]["mean_delta_m"] == 0.1
    assert first["mean_loss"] == pytest.approx(0.2)
    assert (first["episodes"], first["success_rate"], first["mean_pushes"]) == (1, 1.0, 3.0)
    assert second["greedy"]["no_change_rate"] == 1.0
    assert second["explored"]["mean_delta_m"] == pytest.approx(-0.05)
    assert (second["episodes"], second["success_rate"]) == (1, 0.0)
    # Episode 0: M 0.0 -> 0.1 -> 0.15; episode 1: 0.15 -> 0.15 -> 0.10.
    assert (first["mean_initial_m"], first["mean_final_m"], first["mean_peak_m"]) == (
        0.0,
        0.15,
        0.15,
    )
    assert (second["mean_initial_m"], second["mean_final_m"], second["mean_peak_m"]) == (
        0.15,
        0.10,
        0.15,
    )


def test_lower_threshold_failures_count_episodes_whose_m_never_exceeded_it(tmp_path):
    from pushdqn.learning import lower_threshold_failures, plot_lower_threshold_failures

    iterations, episodes = logs()
    # Episode 0: M 0.0 -> 0.1 -> 0.15 (ends at iteration 3); episode 1: 0.15 -> 0.15 -> 0.10.
    failed = lower_threshold_failures(iterations, episodes, thresholds=(0.1, 0.15, 0.2))
    assert failed == {
        0.1: [(3, 0.0)],  # episode 1 started above 0.1: a run at 0.1 would have skipped it
        0.15: [(3, 1.0), (5, 1.0)],  # M must exceed the threshold
        0.2: [(3, 1.0), (5, 1.0)],
    }
    s = learning_summary(iterations, episodes, window=3)
    assert s["lower_threshold_failure_rate"]["0.3"] == {"episodes": 2, "rate": 1.0}
    plot_lower_threshold_failures(iterations, episodes, 40, tmp_path / "lower.png")
    assert (tmp_path / "lower.png").stat().st_size > 1000


def test_an_empty_kind_has_no_rates_and_the_plot_still_draws(tmp_path):
    iterations = [_it(1, False, -0.5, 0.0, 0.0)]
    s = learning_summary(iterations, [], window=10)
    (w,) = s["windows"]
    assert w["explored"] == {
        "pushes": 0,
        "no_change_rate": None,
        "mean_reward": None,
        "mean_delta_m": None,
    }
    assert w["success_rate"] is None
    plot_learning(s, tmp_path / "learning.png")
    assert (tmp_path / "learning.png").stat().st_size > 1000
    with pytest.raises(ValueError, match="window"):
        learning_summary(iterations, [], window=0)


def test_fig3_change_compares_first_and_last_windows_with_wilson_intervals():
    from pushdqn.learning import failure_rate_change

    def run(last_failed: int) -> dict:
        # 10 episodes end in the first 100 iterations, all failed; 10 in the last 100 of 400,
        # `last_failed` of them failed.
        failures = [(10 * k, 1.0) for k in range(1, 11)]
        failures += [(300 + 10 * k, float(k <= last_failed)) for k in range(1, 11)]
        return failure_rate_change(failures, last_iteration=400, span=100)

    change = run(last_failed=2)
    assert change["first"]["iterations"] == [1, 100] and change["last"]["iterations"] == [301, 400]
    assert (change["first"]["episodes"], change["first"]["rate"]) == (10, 1.0)
    assert (change["last"]["episodes"], change["last"]["rate"]) == (10, 0.2)
    assert change["first"]["ci95"] == pytest.approx([0.7225, 1.0], abs=1e-4)
    assert change["last"]["ci95"] == pytest.approx([0.0567, 0.5098], abs=1e-4)
    assert change["falls"] is True
    # 5 of 10: the intervals (0.24-0.76 against 0.72-1) overlap, so the fall is not shown.
    assert run(last_failed=5)["falls"] is False


def test_fig3_change_is_undecided_while_the_windows_overlap():
    from pushdqn.learning import failure_rate_change

    failures = [(10 * k, 1.0) for k in range(1, 16)]
    change = failure_rate_change(failures, last_iteration=150, span=100)
    assert change["falls"] is None
    assert change["last"]["iterations"] == [51, 150] and change["last"]["episodes"] == 10
    assert failure_rate_change([], last_iteration=400, span=100)["falls"] is None
    s = learning_summary(*logs(), window=3)
    assert s["fig3_change"]["falls"] is None and s["fig3_change"]["first"]["episodes"] == 2
    assert set(s["lower_threshold_fig3_change"]) == {"0.3", "0.4", "0.5", "0.6"}


def test_changing_pushes_compare_greedy_and_explored_dm():
    from pushdqn.learning import changing_push_delta_m

    iterations, _ = logs()
    d = changing_push_delta_m(iterations)
    # Greedy pushes that changed the scene: only iteration 3 (+0.05); explored: +0.1 and -0.05.
    assert d["greedy"] == {
        "pushes": 1,
        "mean": pytest.approx(0.05),
        "standard_error": None,
        "share_positive": 1.0,
        "std": None,
        "quartiles": [pytest.approx(0.05)] * 3,
    }
    assert d["explored"]["pushes"] == 2 and d["explored"]["mean"] == pytest.approx(0.025)
    assert d["explored"]["standard_error"] == pytest.approx(0.075)  # sd 0.106 over 2 pushes
    assert d["explored"]["share_positive"] == 0.5
    assert d["explored"]["std"] == pytest.approx(0.15 / 2**0.5)
    # numpy's linear percentiles of (-0.05, +0.1): a quarter, a half and three quarters along.
    assert d["explored"]["quartiles"] == pytest.approx([-0.0125, 0.025, 0.0625])


def test_short_run_digest_of_hand_made_logs():
    from pushdqn.learning import short_run_digest

    d = short_run_digest(*logs())
    assert (d["iterations"], d["episodes"], d["successes"]) == (5, 2, 1)
    assert d["greedy_no_change_rate"] == pytest.approx(2 / 3)  # iterations 1 and 4 of 1, 3, 4
    assert d["greedy_changing_delta_m"]["pushes"] == 1
    assert d["greedy_changing_delta_m"]["mean"] == pytest.approx(0.05)
    # Both episodes end after iteration 2.5; their gains are +0.15 and -0.05.
    assert d["second_half_episodes"] == 2
    assert d["second_half_gain_m"] == pytest.approx(0.05)
    assert d["second_half_gain_m_standard_error"] == pytest.approx(0.1)
    assert d["second_half_final_m"] == pytest.approx(0.125)


def test_digest_difference_adds_the_standard_errors_in_quadrature():
    from pushdqn.learning import digest_difference

    def digest(dm, dm_se, gain, gain_se):
        return {
            "greedy_changing_delta_m": {"mean": dm, "standard_error": dm_se},
            "second_half_gain_m": gain,
            "second_half_gain_m_standard_error": gain_se,
        }

    out = digest_difference(digest(0.01, 0.003, 0.2, None), digest(0.02, 0.004, 0.3, 0.05))
    assert out["greedy_changing_delta_m"]["difference"] == pytest.approx(0.01)
    assert out["greedy_changing_delta_m"]["standard_error"] == pytest.approx(0.005)
    assert out["second_half_gain_m"] == {"difference": None, "standard_error": None}


def test_delta_m_sources_finds_frame_error_that_alternates():
    from pushdqn.learning import delta_m_sources

    # One episode whose M swings 0.5, 0.6, 0.5, 0.6, 0.5: every dM is undone by the next, as a
    # per-frame error would do (correlation -1: all of dM's spread is frame error).
    ms = [0.5, 0.6, 0.5, 0.6, 0.5]
    cells = [500, 1500, 2500, 5000]
    rows = [
        {**_it(i + 1, False, 0.0, ms[i], ms[i + 1]), "change": True, "changed_pixels": c}
        for i, c in enumerate(cells)
    ]
    rows.append({**_it(5, False, -0.5, 0.5, 0.52, ep=1), "change": False, "changed_pixels": 10})
    rows.append({**_it(6, False, -0.5, 0.52, 0.50, ep=1), "change": False, "changed_pixels": 0})
    s = delta_m_sources(rows)
    assert s["consecutive_pairs"] == 4  # 3 in episode 0, 1 in episode 1, none across
    assert s["unchanged_pushes"] == 2
    assert s["unchanged_std"] == pytest.approx(np.std([0.02, -0.02], ddof=1))
    assert [b["pushes"] for b in s["by_changed_cells"]] == [1, 1, 1, 1]
    assert [b["changed_cells"] for b in s["by_changed_cells"]][-1] == [4000, None]
    assert s["by_changed_cells"][1]["mean"] == pytest.approx(-0.1)
    assert s["consecutive_correlation"] == pytest.approx(-1.0)
    assert s["frame_error_share"] == 1.0


def test_training_time_sums_each_attempt_and_skips_the_gaps_between_them():
    stage = "INFO pipelines.stage.train-pushdqn"
    lines = [
        f"2026-12-21 10:00:00,000 {stage}: iteration 50/1000, episode 1, loss 0.1",
        f"2026-12-21 10:30:00,500 {stage}: iteration 100/1000, episode 2, loss 0.1",
        f"2026-12-21 11:00:00,000 {stage}: iteration 150/1000, episode 3, loss 0.1",
        # The machine sat idle for a day; the run resumed from its checkpoint at 100.
        f"2026-12-22 11:00:00,000 {stage}: resuming train-pushdqn in data/runs/x (attempt 2)",
        f"2026-12-22 11:00:01,000 {stage}: resuming from x/last.pt at iteration 100 (episode 2)",
        f"2026-12-22 11:15:00,000 {stage}: iteration 150/1000, episode 3, loss 0.1",
        f"2026-12-22 12:15:00,000 {stage}: iteration 350/1000, episode 9, loss 0.1",
        "a line of some other shape",
    ]
    timed = training_time(lines)
    assert timed["attempts"] == 2
    assert [s["iterations"] for s in timed["per_attempt"]] == [100, 200]
    assert timed["per_attempt"][0]["hours"] == pytest.approx(1.0)
    assert timed["per_attempt"][1]["hours"] == pytest.approx(1.0)
    assert timed["hours"] == pytest.approx(2.0)
    assert timed["iterations_per_h"] == pytest.approx(150.0)
    assert training_time([])["iterations_per_h"] is None
