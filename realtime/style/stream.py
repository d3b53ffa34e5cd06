"""The engine's analysis front on a file, without the dance: (mel frame, tracker state) per video frame.

FileSource -> StreamingMel + BeatTracker -> BeatClock, wired as `realtime.engine.Engine` wires them
(the tracker hears each block before the frames it completes are read; `BeatClock.latest` is the
newest tracker state at or before each frame's last sample), so the style recogniser hears exactly
what it hears in the show. `python -m realtime.style` and `models/train_style.py` read files
through this; a test checks that the engine in auto mode picks the same weights.
"""

from __future__ import annotations

from collections.abc import Iterator
import numpy as np

from realtime.audio import FileSource
from realtime.beats.tracker import BeatState, BeatTracker
from realtime.dance import BeatClock
from realtime.mel import MelConfig, StreamingMel


def analysed_frames(source: FileSource, fps: int = 25,
                    seconds: float | None = None) -> Iterator[tuple[np.ndarray, BeatState | None]]:
    """Each video frame's log-mel frame and the tracker state it sees, from t = 0, reading the
    source as fast as it gives (open it with `FileSource.FAST_BLOCK`, `realtime=False`)."""
    config = MelConfig(source.sample_rate, fps)
    mel, tracker, clock = StreamingMel(config), BeatTracker(source.sample_rate), BeatClock(source.sample_rate)
    limit = None if seconds is None else int(seconds * fps)
    while (block := source.read()) is not None:
        clock.process(tracker.process(block.samples, block.start))
        first = mel.frames_emitted
        for k, frame in enumerate(mel.process(block.samples), start=first):
            if limit is not None and k >= limit:
                return
            clock.frame(config.boundary(k))
            yield frame, clock.latest
