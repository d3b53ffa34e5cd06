"""A procedural dancer for tests and benchmarks, so they run without the mocap data set."""
from __future__ import annotations

import numpy as np

# Standing pose, facing +z (its left is +x), metres, joint order of realtime.skeleton.JOINT_NAMES.
_REST_POSE = np.array([
    (0.00, 0.95, 0.00), (0.00, 1.25, 0.00), (0.00, 1.62, 0.00),
    (0.18, 1.42, 0.00), (0.45, 1.42, 0.00), (0.58, 1.42, 0.00), (0.72, 1.42, 0.00),
    (-0.18, 1.42, 0.00), (-0.45, 1.42, 0.00), (-0.58, 1.42, 0.00), (-0.72, 1.42, 0.00),
    (0.12, 0.98, 0.00), (0.14, 0.52, 0.02), (0.15, 0.09, 0.00), (0.15, 0.03, -0.06), (0.16, 0.03, 0.14),
    (-0.12, 0.98, 0.00), (-0.14, 0.52, 0.02), (-0.15, 0.09, 0.00), (-0.15, 0.03, -0.06), (-0.16, 0.03, 0.14),
], dtype=np.float32)

_LEFT_FOREARM_TO_HAND = slice(4, 7)
_RIGHT_FOREARM_TO_HAND = slice(8, 11)


def rest_pose() -> np.ndarray:
    """The standing T-pose [21, 3] (arms straight out sideways at shoulder height)."""
    return _REST_POSE.copy()


def synthetic_dance(frames: int, fps: float = 25.0, travel_m: float = 0.8) -> np.ndarray:
    """[frames, 21, 3] float32: the T-pose travelling over the floor, bobbing and waving its arms."""
    time = np.arange(frames, dtype=np.float64)[:, None] / fps
    poses = np.repeat(_REST_POSE[None].astype(np.float64), frames, axis=0)
    poses[:, :, 0] += travel_m * np.sin(2 * np.pi * time / 8.0)
    poses[:, :, 2] += 0.5 * travel_m * np.sin(2 * np.pi * time / 5.0)
    poses[:, :, 1] += 0.04 * np.sin(2 * np.pi * time * 2.0)
    wave = 0.35 * np.sin(2 * np.pi * time * 1.0)
    poses[:, _LEFT_FOREARM_TO_HAND, 1] += wave * np.array([0.5, 0.75, 1.0])
    poses[:, _RIGHT_FOREARM_TO_HAND, 1] -= wave * np.array([0.5, 0.75, 1.0])
    return poses.astype(np.float32)
