"""Stages between the model's frame rate and the display's: pose interpolation and the beat pulse.

Both are queried with a render time in seconds on the audio sample clock (frame k of the model at
k / fps), so the same objects serve the live show (fed as frames and beats arrive) and an offline
file render (fed everything up front).
"""
from __future__ import annotations

import bisect
import math
import threading
from collections.abc import Iterable

import numpy as np


class PoseTimeline:
    """Holds the latest pose frames with their indices; returns the pose at any time by linear
    interpolation between the two neighbouring frames, holding the first/last frame outside them.

    Non-finite poses are refused (counted in `rejected`) so a glitch upstream cannot blank the show.
    Thread-safe: the model thread may push while the render thread reads.
    """

    def __init__(self, fps: float = 25.0, capacity: int = 256) -> None:
        if fps <= 0 or capacity < 2:
            raise ValueError("PoseTimeline needs fps > 0 and capacity >= 2")
        self.fps = float(fps)
        self.capacity = capacity
        self._lock = threading.Lock()
        self.reset()

    @classmethod
    def from_array(cls, poses: np.ndarray, fps: float = 25.0) -> PoseTimeline:
        timeline = cls(fps=fps, capacity=max(len(poses), 2))
        for index, pose in enumerate(poses):
            timeline.push(index, pose)
        return timeline

    def reset(self) -> None:
        with self._lock:
            self._indices: list[int] = []
            self._poses: list[np.ndarray] = []
            self.rejected = 0

    def __len__(self) -> int:
        return len(self._indices)

    def push(self, index: int, pose: np.ndarray) -> bool:
        """Add model frame `index` (it plays at index / fps). Returns False if the pose was refused."""
        pose = np.asarray(pose, dtype=np.float32)
        if pose.ndim != 2 or pose.shape[1] != 3 or not np.isfinite(pose).all():
            with self._lock:
                self.rejected += 1
            return False
        with self._lock:
            slot = bisect.bisect_left(self._indices, index)
            if slot < len(self._indices) and self._indices[slot] == index:
                self._poses[slot] = pose
            else:
                self._indices.insert(slot, index)
                self._poses.insert(slot, pose)
            if len(self._indices) > self.capacity:
                del self._indices[0], self._poses[0]
        return True

    def process(self, time: float) -> np.ndarray | None:
        """The pose at `time` seconds, or None before any frame has arrived."""
        position = time * self.fps
        with self._lock:
            if not self._indices:
                return None
            after = bisect.bisect_right(self._indices, position)
            if after == 0:
                return self._poses[0]
            if after == len(self._indices):
                return self._poses[-1]
            i0, i1 = self._indices[after - 1], self._indices[after]
            before, later = self._poses[after - 1], self._poses[after]
        return before + (later - before) * np.float32((position - i0) / (i1 - i0))


class BeatPulse:
    """A visual accent per beat: 1 at the beat time, decaying exponentially until the next one.

    Beats may be given up front (offline, a list of times) or as they fire (`on_beat`, live, from
    any thread).
    """

    def __init__(self, decay_s: float = 0.25, beats: Iterable[float] = (), capacity: int = 64) -> None:
        if decay_s <= 0:
            raise ValueError("BeatPulse needs decay_s > 0")
        self.decay_s = decay_s
        self._initial = sorted(float(b) for b in beats)
        self.capacity = max(capacity, len(self._initial))
        self._lock = threading.Lock()
        self.reset()

    def reset(self) -> None:
        with self._lock:
            self._beats = list(self._initial)

    def on_beat(self, time: float) -> None:
        if not math.isfinite(time):
            return
        with self._lock:
            bisect.insort(self._beats, float(time))
            if len(self._beats) > self.capacity:
                del self._beats[0]

    def since_beat(self, time: float) -> float:
        """Seconds since the latest beat at or before `time` (inf if none)."""
        with self._lock:
            latest = bisect.bisect_right(self._beats, time)
            return math.inf if latest == 0 else time - self._beats[latest - 1]

    def pulse(self, time: float) -> float:
        return math.exp(-self.since_beat(time) / self.decay_s)
