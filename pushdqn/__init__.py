"""pushdqn: the push environment, the baselines, the pushing Deep Q-Network and its benchmark.

datagen is imported first because MuJoCo reads MUJOCO_GL once, when it is first imported, and
datagen picks the headless backend before that (datagen/gl.py); pushdqn modules import mujoco.
"""

import datagen  # noqa: F401
