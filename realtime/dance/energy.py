"""The energy control as an output stage: scale the motion around its running centre."""

from __future__ import annotations

import numpy as np

from realtime.pose import HEIGHT, TURN, UNIT_SLICE, VELOCITY


class EnergyScale:
    """Scales bone directions, pelvis height, travel and turn around a running mean of about
    `centre_frames` frames (1 s at 25 fps). Output only: forward kinematics renormalises the bone
    vectors, so bone lengths stay exact; energy 1 passes the features through unchanged."""

    def __init__(self, centre_frames: int = 25) -> None:
        self.centre_frames = centre_frames
        self.reset()

    def reset(self) -> None:
        self._centre: np.ndarray | None = None

    def process(self, features: np.ndarray, energy: float) -> np.ndarray:
        if self._centre is None:
            self._centre = features.astype(np.float64)
        self._centre += (features - self._centre) / self.centre_frames
        if energy == 1.0:
            return features
        out = features.copy()
        for part in (UNIT_SLICE, slice(HEIGHT, HEIGHT + 1)):
            out[part] = self._centre[part] + energy * (features[part] - self._centre[part])
        out[VELOCITY] = energy * features[VELOCITY]
        out[TURN] = energy * features[TURN]
        return out
