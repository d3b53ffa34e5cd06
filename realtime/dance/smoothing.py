"""Causal output smoothing of the dance: a One Euro filter on the pose features.

A sampling model's frame-to-frame noise shows as jitter: high joint accelerations that the real
dances do not have (it dominates FID_k and the foot-contact score). The One Euro filter (Casiez,
Roussel & Vogel, CHI 2012) low-passes each feature with a cutoff that rises with the feature's own
speed, so slow drifts are smoothed hard and fast moves pass with little lag. It runs on the pose
features before forward kinematics, so bone lengths stay exact; it is output-only (the model is fed
back its own unsmoothed poses, so its dynamics are unchanged).
"""

from __future__ import annotations

import math

import numpy as np


class OneEuroSmoother:
    """`process(features)` once per frame, `reset()` between dances; `min_cutoff_hz=None` = off."""

    def __init__(self, fps: int, min_cutoff_hz: float | None, beta: float = 0.0,
                 derivative_cutoff_hz: float = 1.0) -> None:
        if min_cutoff_hz is not None and not (min_cutoff_hz > 0 and beta >= 0 and derivative_cutoff_hz > 0):
            raise ValueError("smoothing needs min_cutoff_hz > 0, beta >= 0, derivative_cutoff_hz > 0")
        self.fps = fps
        self.min_cutoff_hz = min_cutoff_hz
        self.beta = beta
        self._derivative_alpha = self._alpha(derivative_cutoff_hz)
        self._fixed_alpha = self._alpha(min_cutoff_hz) if min_cutoff_hz is not None else 1.0
        self.reset()

    def _alpha(self, cutoff_hz: float | np.ndarray) -> float | np.ndarray:
        tau = 1.0 / (2.0 * math.pi * cutoff_hz)
        return 1.0 / (1.0 + tau * self.fps)

    def reset(self) -> None:
        self._value: np.ndarray | None = None
        self._speed: np.ndarray | None = None

    def process(self, features: np.ndarray) -> np.ndarray:
        if self.min_cutoff_hz is None:
            return features
        if self._value is None:
            self._value = features.astype(np.float64)
            self._speed = np.zeros_like(self._value)
            return features
        if self.beta:  # the speed estimate only matters to the speed term
            speed = (features - self._value) * self.fps
            self._speed += self._derivative_alpha * (speed - self._speed)
            alpha = self._alpha(self.min_cutoff_hz + self.beta * np.abs(self._speed))
        else:
            alpha = self._fixed_alpha
        self._value += alpha * (features - self._value)
        return self._value.astype(np.float32)
