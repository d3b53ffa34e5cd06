"""The 21-joint skeleton as the renderer draws it (order of tang2018/skeleton.json)."""
from __future__ import annotations

JOINT_NAMES: tuple[str, ...] = (
    "pelvis", "spine", "head",
    "L_shoulder", "L_elbow", "L_forearm", "L_hand",
    "R_shoulder", "R_elbow", "R_forearm", "R_hand",
    "L_hip", "L_knee", "L_ankle", "L_heel", "L_toe",
    "R_hip", "R_knee", "R_ankle", "R_heel", "R_toe",
)

# Drawing bones of skeleton.json: the kinematic tree plus the girdles, the foot soles and the
# spine-hip struts that give the trunk a readable shape.
BONES: tuple[tuple[int, int], ...] = (
    (0, 1), (1, 2), (1, 3), (3, 4), (4, 5), (5, 6), (1, 7), (7, 8), (8, 9), (9, 10),
    (0, 11), (11, 12), (12, 13), (13, 14), (13, 15), (0, 16), (16, 17), (17, 18), (18, 19), (18, 20),
    (3, 7), (11, 16), (14, 15), (19, 20), (1, 11), (1, 16),
)

HEAD_JOINT = JOINT_NAMES.index("head")
PELVIS_JOINT = JOINT_NAMES.index("pelvis")


def bone_side(bone: tuple[int, int], joint_names: tuple[str, ...] = JOINT_NAMES) -> str:
    """'left' / 'right' for a bone inside one limb (both ends L_ or R_), else 'center'.

    Colouring the sides apart lets an audience read the dance (which foot, which arm) at a glance;
    the trunk, the collar and hip struts and the girdles stay neutral.
    """
    prefixes = {joint_names[j][:2] for j in bone}
    if prefixes == {"L_"}:
        return "left"
    if prefixes == {"R_"}:
        return "right"
    return "center"
