"""The reward of Eq. 2 and the Q-learning target of Eq. 3.

    Eq. 2   r = sign(dM) * (10 dM)^2   if the push changed the scene (more than c heightmap cells
                                        moved by more than 1 cm), else -0.5;   dM = M(s') - M(s)
    Eq. 3   y = r + gamma * Q(s', argmax_a' Q(s', a'))   (no bootstrap past a terminal step)

Squaring keeps the reward's sign but weighs large changes of the score M more than small ones;
the -0.5 punishes pushes that touched nothing.
"""

from __future__ import annotations

import math

NO_CHANGE_REWARD = -0.5
REWARD_SCALE = 10.0
GAMMA = 0.5  # the paper's discount


def push_reward(
    score_before: float,
    score_after: float,
    changed: bool,
    scale: float = REWARD_SCALE,
    no_change: float = NO_CHANGE_REWARD,
) -> float:
    """Eq. 2; `scale` and `no_change` are its constants (10 and -0.5 in the paper)."""
    if not changed:
        return no_change
    delta = score_after - score_before
    return math.copysign((scale * delta) ** 2, delta) if delta else 0.0


def q_target(reward: float, next_q: float, terminal: bool, gamma: float = GAMMA) -> float:
    """Eq. 3 with next_q = Q(s', a*) for the a* the online network chooses in s' (evaluated by
    the target network when there is one)."""
    return reward if terminal else reward + gamma * next_q
