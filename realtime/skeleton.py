"""The 21-joint skeleton every pose in Choreo uses: the one table of joint names, tree and bones.

Copied from the data set's skeleton.json (tang2018) so that the OSC feed, the renderer and the
dance model agree on the joint order without the data set, which users' clones do not have
(tests check this table against the file where it is present). Link lengths are not fixed here:
they come from the training data and ship in each model's metadata (`realtime.pose.Skeleton`).
"""
from __future__ import annotations

JOINT_NAMES: tuple[str, ...] = (
    "pelvis", "spine", "head",
    "L_shoulder", "L_elbow", "L_forearm", "L_hand",
    "R_shoulder", "R_elbow", "R_forearm", "R_hand",
    "L_hip", "L_knee", "L_ankle", "L_heel", "L_toe",
    "R_hip", "R_knee", "R_ankle", "R_heel", "R_toe",
)
N_JOINTS = len(JOINT_NAMES)

# Kinematic tree: parent joint of each joint (-1 for the pelvis, the root), parents before children.
PARENTS: tuple[int, ...] = (-1, 0, 1, 1, 3, 4, 5, 1, 7, 8, 9, 0, 11, 12, 13, 13, 0, 16, 17, 18, 18)

# Drawing bones: the 20 tree links, then the shoulder and hip girdles, the foot soles and the
# spine-hip struts that give the trunk a readable shape.
BONES: tuple[tuple[int, int], ...] = (
    (0, 1), (1, 2), (1, 3), (3, 4), (4, 5), (5, 6), (1, 7), (7, 8), (8, 9), (9, 10),
    (0, 11), (11, 12), (12, 13), (13, 14), (13, 15), (0, 16), (16, 17), (17, 18), (18, 19), (18, 20),
    (3, 7), (11, 16), (14, 15), (19, 20), (1, 11), (1, 16),
)
