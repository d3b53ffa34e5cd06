"""Inertialization: at a switch the output keeps the old motion's offset and lets it decay.

No cross-fade (which blends two motions and floats the feet for its whole length): the new clip plays
at once, plus an offset that starts at (old - new) in value and velocity and dies out like a
critically damped spring, so position and velocity stay continuous through the switch.
"""

from __future__ import annotations

import math

import numpy as np


class InertialOffset:
    """A decaying offset on a feature vector: `switch(old, new, old_velocity, new_velocity)` at a
    transition, `process(value)` once per frame returns value + the offset at this frame."""

    def __init__(self, size: int, fps: int, halflife_s: float = 0.15) -> None:
        if not halflife_s > 0:
            raise ValueError("inertialization half-life must be > 0")
        self._damping = 2.0 * math.log(2.0) / halflife_s  # half the critical damping coefficient
        self._dt = 1.0 / fps
        self._size = size
        self.reset()

    def reset(self) -> None:
        self.offset = np.zeros(self._size)
        self._velocity = np.zeros(self._size)  # of the offset, per second

    def switch(self, old: np.ndarray, new: np.ndarray, old_step: np.ndarray, new_step: np.ndarray) -> None:
        """old/new: the two motions' values at this frame; *_step: their change over one frame."""
        self.offset += old - new
        self._velocity += (old_step - new_step) / self._dt

    def process(self, value: np.ndarray) -> np.ndarray:
        out = value + self.offset
        y, dt = self._damping, self._dt
        j = self._velocity + self.offset * y
        decay = math.exp(-y * dt)
        self.offset = decay * (self.offset + j * dt)
        self._velocity = decay * (self._velocity - j * y * dt)
        return out
