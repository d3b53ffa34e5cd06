"""Turns the beat tracker's per-hop BeatStates into one BeatPhase per video frame."""

from __future__ import annotations

from realtime.dance.runtime import BeatPhase


class BeatClock:
    """Collects BeatStates (any object with sample, beat, bpm, phase, next_beat_sample, and optionally
    downbeat, bar_position, meter) and answers, for each video-frame boundary, whether a beat (and a
    downbeat) fired since the previous boundary, the phase to the next beat at that boundary
    (extrapolated from the latest state the tracker has produced) and the place in the bar.
    """

    def __init__(self, sample_rate: int, default_bpm: float = 120.0) -> None:
        self.sample_rate = sample_rate
        self.default_bpm = default_bpm
        self.reset()

    def reset(self) -> None:
        self._pending: list = []
        self._latest = None

    @property
    def latest(self):
        """The newest tracker state at or before the last frame boundary asked for (None at first)."""
        return self._latest

    def process(self, states: list) -> None:
        self._pending.extend(states)

    def frame(self, boundary: int) -> BeatPhase:
        """BeatPhase for the video frame that ends at sample `boundary`.

        States come in clock order (the tracker's), so those due are a prefix of the pending list."""
        pending = self._pending
        due = 0
        fired = downbeat = False
        for state in pending:
            if state.sample > boundary:
                break
            fired = fired or bool(state.beat)
            downbeat = downbeat or bool(getattr(state, "downbeat", False))
            due += 1
        if due:
            self._latest = pending[due - 1]
            del pending[:due]
        state = self._latest
        if state is None or not state.bpm or state.bpm <= 0:
            return BeatPhase(fired, 0.0, 60.0 / self.default_bpm)
        period = 60.0 / state.bpm * self.sample_rate
        last_beat = state.next_beat_sample - period
        phase = (boundary - last_beat) / period
        return BeatPhase(fired, float(min(max(phase, 0.0), 1.0)), 60.0 / state.bpm, downbeat,
                         int(getattr(state, "bar_position", 1)), int(getattr(state, "meter", 4)))
