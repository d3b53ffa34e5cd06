"""Which joints and bones the renderer draws with a look of their own (the head, the two sides).

The skeleton itself (`JOINT_NAMES`, the drawing `BONES`) is the canonical table in `realtime.skeleton`.
"""
from __future__ import annotations

from realtime.skeleton import JOINT_NAMES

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
