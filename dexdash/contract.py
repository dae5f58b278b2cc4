"""The contract between policies, envs and files: names, sizes and index slices.

The simulator, the real robot, the policies and the files all speak it, so it belongs to
none of them (`dexdash.sim.constants` keeps only the simulator's own numbers).

The 46-dim action is DexCap's bimanual layout (absolute palm poses, quaternions
w x y z, then right and left LEAP hand joints in LEAP hardware index order).
"""

from __future__ import annotations

import numpy as np

ACTION_DIM = 46
RIGHT_POS_SLICE = slice(0, 3)
LEFT_POS_SLICE = slice(3, 6)
RIGHT_QUAT_SLICE = slice(6, 10)
LEFT_QUAT_SLICE = slice(10, 14)
RIGHT_HAND_SLICE = slice(14, 30)
LEFT_HAND_SLICE = slice(30, 46)
ACTION_SLICES: dict[str, slice] = {
    "right_pos": RIGHT_POS_SLICE,
    "left_pos": LEFT_POS_SLICE,
    "right_quat": RIGHT_QUAT_SLICE,
    "left_quat": LEFT_QUAT_SLICE,
    "right_hand": RIGHT_HAND_SLICE,
    "left_hand": LEFT_HAND_SLICE,
}

SIDES = ("right", "left")
ARM_DOF = 7
HAND_DOF = 16

CONTROL_HZ = 20.0
CONTROL_DT_S = 1.0 / CONTROL_HZ

# Hand joint conventions of the action and of `robot0_eef_hand`.
#   "dexcap":  a = q_sim / 2   (DexCap stores (q_hw - pi) / 2 and q_sim = q_hw - pi)
#   "radians": q_sim, the MuJoCo joint angle (0 = flat open hand)
# Both are in LEAP hardware index order: joint k of a hand is named "k".
HAND_CONVENTIONS = ("dexcap", "radians")
DEXCAP_HAND_SCALE = 0.5

CAMERAS = ("agentview", "top", "right_wrist", "left_wrist")
# How the robot is drawn: Menagerie's Panda and LEAP meshes, or the primitive collision geoms.
ROBOT_VISUALS = ("meshes", "primitive")

# The object sets of a task that has several (the env's `objects`): the objects its
# demonstrations show, and others of new shapes and sizes, as DexCap evaluates.
OBJECT_SETS = ("train", "unseen")

# Observation keys every task provides (low-dim).
OBS_EEF_POS = "robot0_eef_pos"  # (6,) right xyz, left xyz, metres, world frame
OBS_EEF_QUAT = "robot0_eef_quat"  # (8,) right wxyz, left wxyz
OBS_EEF_HAND = "robot0_eef_hand"  # (32,) right 16, left 16, in the env's hand convention
OBS_OBJECT_POS = "object_pos"  # (3,) task object position, world frame
OBS_OBJECT_QUAT = "object_quat"  # (4,) task object orientation, wxyz
LOW_DIM_OBS_KEYS = (OBS_EEF_POS, OBS_EEF_QUAT, OBS_EEF_HAND, OBS_OBJECT_POS, OBS_OBJECT_QUAT)
OBS_POINTCLOUD = "pointcloud"


def image_obs_key(camera: str) -> str:
    """The observation key of a camera's RGB image."""
    return f"{camera}_image"


# robomimic's env_args "type": 1 robosuite, 2 gym, 3 iGibson. dexdash envs use their own.
DEXDASH_ENV_TYPE = 10

# Panda home pose (qpos = ctrl), from the Menagerie model.
PANDA_HOME_QPOS = np.array([0.0, 0.0, 0.0, -1.57079, 0.0, 1.57079, -0.7853])
