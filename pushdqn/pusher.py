"""The pusher: a kinematic (mocap) cylinder fingertip, added to datagen's heap scene through its
`extend` hook (datagen.scene.build_spec), so that datagen itself knows nothing of pushing.

It collides with the objects but sits in a geom group that is never drawn, so captures show the
heap only; between pushes it waits far away, outside every camera view.
"""

from __future__ import annotations

import mujoco

from datagen.scene import CONTACT_SOLREF, PARK_DISTANCE_M

PUSHER_BODY = "pusher"
PUSHER_GROUP = 4  # MuJoCo draws geom groups 0-2 by default; datagen's hulls are group 3
PUSHER_RADIUS_M = 0.01  # a 2 cm wide, 6 cm tall fingertip (a closed gripper's size)
PUSHER_HALF_LENGTH_M = 0.03
PUSHER_PARK_M = (-PARK_DISTANCE_M, -PARK_DISTANCE_M, 1.0)


def add_pusher(spec: mujoco.MjSpec) -> None:
    """Add the pusher body, parked, to a heap scene's spec (compile_scene's `extend`)."""
    body = spec.worldbody.add_body()
    body.name = PUSHER_BODY
    body.mocap = True  # moved by setting data.mocap_pos: its path is given, not simulated
    body.pos = list(PUSHER_PARK_M)
    tip = body.add_geom()
    tip.name = "pusher_tip"
    tip.type = mujoco.mjtGeom.mjGEOM_CYLINDER
    tip.size = [PUSHER_RADIUS_M, PUSHER_HALF_LENGTH_M, 0.0]
    tip.group = PUSHER_GROUP
    tip.friction = [0.5, 0.005, 0.0001]
    tip.solref = list(CONTACT_SOLREF)


def pusher_mocap(model: mujoco.MjModel) -> int:
    """The pusher's index into data.mocap_pos of a model compiled with `add_pusher`."""
    body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, PUSHER_BODY)
    if body < 0:
        raise ValueError(
            f"the model has no {PUSHER_BODY!r} body; compile the scene with "
            "extend=pushdqn.pusher.add_pusher"
        )
    return int(model.body_mocapid[body])
