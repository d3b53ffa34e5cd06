"""Frame sinks: where each ShowFrame goes (OSC feed, --out files, the renderer's timeline)."""

from __future__ import annotations

import threading
from collections.abc import Callable

import numpy as np

from realtime.engine import ShowFrame
from realtime.osc.schema import STYLES, BeatEvent, FeedFrame
from realtime.osc.sender import OscFeed
from realtime.recorder import ShowRecorder
from realtime.render.timeline import BeatPulse, PoseTimeline


class OscSink:
    """Publishes every frame on the OSC feed (all targets, chosen schema)."""

    def __init__(self, feed: OscFeed, model_styles: list[str]) -> None:
        self.feed = feed
        self._order = [model_styles.index(name) if name in model_styles else None for name in STYLES]

    def process(self, frame: ShowFrame) -> None:
        weights = tuple(0.0 if i is None else frame.style_weights[i] for i in self._order)
        beat = None
        if frame.beat_index is not None:
            beat = BeatEvent(frame.beat_index, frame.bpm, frame.confidence, frame.bar_position,
                             frame.meter)
        self.feed.process(FeedFrame(index=frame.index, time=frame.time, pose=frame.pose, beat=beat,
                                    phase=frame.phase, tempo=frame.bpm, style=frame.style,
                                    style_weights=weights))


class RecorderSink:
    """Writes poses.npy / beats.txt as frames arrive (see ShowRecorder). A write that fails (a full
    disk) is not one more counted sink error: `on_error` hears it once, to stop the show, since
    the files can no longer hold what is danced."""

    def __init__(self, recorder: ShowRecorder, on_error: Callable[[str], None]) -> None:
        self.recorder = recorder
        self.on_error = on_error
        self.error: str | None = None

    def process(self, frame: ShowFrame) -> None:
        if self.error is not None:
            return
        try:
            self.recorder.process(frame.pose, frame.time if frame.beat_index is not None else None)
        except OSError as error:
            self.error = str(error)
            self.on_error(self.error)


class StageSink:
    """What the renderer reads: the pose timeline and beat pulse, shared with the GL thread.

    The engine thread pushes; the GL thread asks for the pose at its render time. A lock keeps the
    two consistent; both sides hold it only for a list insert or an interpolation.
    """

    def __init__(self, fps: int, pulse_decay_s: float, keep_history: bool = False) -> None:
        self.timeline = PoseTimeline(fps=fps, capacity=4 * fps)
        self.pulse = BeatPulse(pulse_decay_s)
        self.lock = threading.Lock()
        self.latest_time = 0.0
        self.keep_history = keep_history  # every pose and beat, for rendering a video afterwards
        self.all_poses: list[np.ndarray] = []
        self.beat_times: list[float] = []

    def process(self, frame: ShowFrame) -> None:
        with self.lock:
            self.timeline.push(frame.index, frame.pose)
            if frame.beat_index is not None:
                self.pulse.on_beat(frame.time)
                if self.keep_history:
                    self.beat_times.append(frame.time)
            self.latest_time = frame.time
        if self.keep_history:
            self.all_poses.append(frame.pose)
