"""Eq. 2 and Eq. 3 on fixed numbers."""

from __future__ import annotations

import pytest

from pipelines.config import load_config
from pipelines.errors import ConfigError
from pushdqn.reward import GAMMA, push_reward, q_target
from pushdqn.scoring import env_config, training_env_spec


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


def test_eq2_constants_are_settings_that_reach_the_environment():
    assert push_reward(0.30, 0.35, changed=True, scale=20.0) == pytest.approx(1.0)
    assert push_reward(0.5, 0.9, changed=False, no_change=-0.2) == -0.2
    sets = [
        "pushdqn.reward_scale=20",
        "pushdqn.no_change_reward=-0.2",
        "pushdqn.change_pixels=50",
        "pushdqn.change_threshold_m=0.005",
    ]
    cfg = load_config("smoke", overrides=sets).pushdqn
    env_cfg = env_config(training_env_spec(cfg, "best.pt"))
    assert (env_cfg.reward_scale, env_cfg.no_change_reward) == (20.0, -0.2)
    assert (env_cfg.change_pixels, env_cfg.change_threshold_m) == (50, 0.005)
    with pytest.raises(
        ConfigError, match=r"\[pushdqn\]: need reward_scale > 0 and no_change_reward <= 0"
    ):
        load_config("smoke", overrides=["pushdqn.no_change_reward=0.5"])
