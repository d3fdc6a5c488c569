"""What the push environment needs of its score function (Eq. 1), as types.

The frozen Mask-RG (`maskrg.scorer.Scorer`, returning `ScoredScene(SegScore, Prediction)`) is
one; tests plug in oracles with the same shape. The prediction travels with the score, so that
`PushEnv` hands it on in `info["prediction"]` and nobody reads it back from the scorer.

Protocols only (structural: nothing has to inherit from them), so this module imports neither
torch nor MuJoCo.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

import numpy as np

if TYPE_CHECKING:
    from maskrg.inference import Prediction


class SceneScore(Protocol):
    """M of one scene and its counts (maskrg.scorer.SegScore is one)."""

    @property
    def score(self) -> float: ...

    @property
    def n_true(self) -> int: ...

    @property
    def n_false_neg(self) -> int: ...


class ScoreResult(Protocol):
    """A scored scene: the score and the detections it was computed from (None: a scorer
    without masks to show, e.g. a test oracle)."""

    @property
    def score(self) -> SceneScore: ...

    @property
    def prediction(self) -> Prediction | None: ...


class ScoreFn(Protocol):
    """Scores the camera's view of a scene: depth in metres, the ground-truth instance ids at
    the same resolution (0: background) and the number of objects dropped into the scene (an
    object pushed out of view still counts as a false negative)."""

    def __call__(
        self, depth_m: np.ndarray, instance_ids: np.ndarray, n_objects: int
    ) -> ScoreResult: ...
