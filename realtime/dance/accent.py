"""Beat accent: the dance slows into each beat and speeds through the off-beat, so its key poses land
on the beats.

Neither shipped model learned beat-timed motion: its joint-speed minima fall anywhere in the beat
(BAS about level with its own half-beat-shift control). Dancers accent a beat by decelerating into
it, so this stage time-warps the model's output on its way out: it shows the frame from `lag` frames
ago, with

    lag = depth * period * fps / (2 pi) * (1 + sin(2 pi phase)),

so shown time runs at rate 1 - depth * cos(2 pi phase): slowest (1 - depth) on the beat, fastest
(1 + depth) half a beat later, and exactly one beat of dance per beat, so nothing is skipped or
repeated. The root's velocity and turn are scaled by the rate too, so the dancer still travels the
floor as the model stepped it. It is causal: the lag is never negative, at most depth * period * fps
/ pi frames (0.4 frames at 120 BPM and depth 0.1). Output only, like the smoothing: the model
is fed back its own unwarped poses.
"""

from __future__ import annotations

import math

import numpy as np

from realtime.pose import FEATURES, TURN, VELOCITY

MAX_PERIOD_S = 2.0  # the runtime clamps the beat period to 0.2..2 s


class BeatAccent:
    """`process(features, phase, period_s)` once per frame, `reset()` between dances; depth 0 = off."""

    def __init__(self, fps: int, depth: float) -> None:
        if not 0.0 <= depth <= 1.0:
            raise ValueError(f"beat accent depth must be within 0..1, got {depth}")
        self.fps = fps
        self.depth = float(depth)
        self._scale = self.depth * fps / (2.0 * math.pi)
        size = int(math.ceil(2.0 * self._scale * MAX_PERIOD_S)) + 2
        self._frames = np.zeros((size, FEATURES), np.float64)
        self.reset()

    def reset(self) -> None:
        self._count = 0
        self._lag: float | None = None

    @property
    def lag_frames(self) -> float:
        """How far behind the model the shown pose is, in frames (0 before the first frame)."""
        return self._lag or 0.0

    def process(self, features: np.ndarray, phase: float, period_s: float) -> np.ndarray:
        if not self.depth:
            return features
        size = len(self._frames)
        newest = self._count % size
        self._frames[newest] = features
        self._count += 1
        if math.isfinite(phase) and math.isfinite(period_s):
            period = min(max(period_s, 0.0), MAX_PERIOD_S)
            lag = self._scale * period * (1.0 + math.sin(2.0 * math.pi * phase))
        else:  # a broken beat clock holds the warp where it was
            lag = self._lag or 0.0
        lag = min(lag, self._count - 1)  # the first frames have no history to show
        # shown time advanced 1 - (change of lag) frames; a re-phased tracker can jump the lag
        rate = 1.0 if self._lag is None else min(max(1.0 - (lag - self._lag), 0.0), 2.0)
        self._lag = lag
        back = int(lag)
        weight = lag - back
        later = self._frames[(newest - back) % size]
        earlier = self._frames[(newest - back - 1) % size] if weight else later
        out = later + weight * (earlier - later)
        out[VELOCITY] *= rate
        out[TURN] *= rate
        return out.astype(np.float32)
