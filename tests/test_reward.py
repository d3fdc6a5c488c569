"""Eq. 2 and Eq. 3 on fixed numbers."""

from __future__ import annotations

import pytest

from pushdqn.reward import GAMMA, push_reward, q_target


def test_reward_is_the_signed_square_of_ten_times_the_score_change():
    assert push_reward(0.50, 0.60, changed=True) == pytest.approx(1.0)
    assert push_reward(0.60, 0.50, changed=True) == pytest.approx(-1.0)
    assert push_reward(0.30, 0.35, changed=True) == pytest.approx(0.25)
    assert push_reward(0.40, 0.40, changed=True) == 0.0


def test_a_push_that_changed_nothing_costs_half_a_point_whatever_the_score_did():
    assert push_reward(0.5, 0.9, changed=False) == -0.5
    assert push_reward(0.5, 0.1, changed=False) == -0.5


def test_target_bootstraps_with_gamma_one_half_except_at_a_terminal_step():
    assert GAMMA == 0.5
    assert q_target(1.0, 2.0, terminal=False) == pytest.approx(2.0)
    assert q_target(-0.5, 4.0, terminal=False) == pytest.approx(1.5)
    assert q_target(1.0, 2.0, terminal=True) == 1.0
    assert q_target(1.0, 2.0, terminal=False, gamma=0.9) == pytest.approx(2.8)
