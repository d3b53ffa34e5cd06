"""Ableton Link: Choreo as a peer in the session that DJ software, Live, Resolume and TouchDesigner share.

`LinkBeat` is the per-frame beat stage between the tracker's BeatClock and the dance runtime:

- lead (`--link`): the dance keeps the tracker's beat, unchanged, and Choreo publishes what it
  hears: the session tempo is set to the tracker's and the session's beat grid is moved onto the
  beats Choreo hears (Link's `forceBeatAtTime`, the call Link provides for bridging an outside
  clock), so every peer locks to the music.
- follow (`--link-follow`, or `P/link/follow 1` over OSC): while the session has another peer, the
  dance takes its beat phase and tempo from the session (a DJ's clock beats any audio tracker);
  with no peer, or follow switched off, the tracker drives again. The tracker runs all along.

Switching clocks glides: the beat position Choreo dances to stays continuous and the offset
between the old clock's and the new clock's grid decays to a whole number of beats with a time
constant of `GLIDE_S` (never backwards). A tempo change glides too: the period the dance is given
moves to the new one with the same time constant, while the beat grid itself is the session's at
once (beats stay on the DJ's grid). The session's grid is known ahead, so while it drives, a beat
fires on the frame nearest to it (up to half a frame early) rather than on the first frame after it.

A frame's Link time is the moment its outputs leave, not the moment the engine starts it: the
beat is decided before the dance step, and the step and the sinks of a beat frame (the motion
matcher chooses its clip on a beat) take a few milliseconds, more on a busy machine, which a beat
at the edge of its half frame adds to its offset. Link's own advice is that a beat is for when
the output is seen: the engine says when a frame has left (`sent`), and the session is read at a
frame's start plus the median start-to-send time of the recent beat frames, at most half a
frame. The measured offsets against another peer are in docs/stage-sync.md.
"""

from __future__ import annotations

import math
import statistics
from collections import deque
from dataclasses import dataclass

from realtime.dance import BeatPhase

GLIDE_S = 0.5            # time constant of a clock switch and of a tempo change
TEMPO_TOLERANCE_BPM = 0.05  # lead: the session tempo is re-set when the tracker's differs by more
PHASE_TOLERANCE = 0.02   # lead: the session grid is moved when it is off the heard beats by more (beats)
QUANTUM = 4.0            # beats per bar, Link's quantum
_SETTLED = 1e-3          # a grid offset this close to a whole beat counts as none
LATENCY_BEATS = 16       # beat frames whose start-to-send time the output latency is the median of


class LinkError(RuntimeError):
    """Ableton Link cannot be used (the binding is missing)."""


def open_link(bpm: float):
    """An enabled Link instance (LinkPython-extern), or a LinkError that says how to get it."""
    try:
        import link
    except ImportError:
        raise LinkError("Ableton Link needs the LinkPython-extern package: pip install LinkPython-extern") from None
    session = link.Link(float(bpm))
    session.enabled = True
    return session


@dataclass
class LinkStats:
    """What the report says about Link: which clock drove how many frames, what was published."""

    link_frames: int = 0        # frames whose beat came from the session
    tracker_frames: int = 0     # frames whose beat came from the tracker (settled or gliding)
    switches: int = 0           # changes of the driving clock
    peers_max: int = 0
    tempo_sets: int = 0         # lead: session tempo set to the tracker's
    grid_moves: int = 0         # lead: session beat grid moved onto the heard beats
    session_bpm: float = 0.0    # the session's tempo at the last frame

    @property
    def driver(self) -> str:
        """The clock that drove the show: tracker, link, or both (most frames first)."""
        if self.link_frames and self.tracker_frames:
            return "link+tracker" if self.link_frames >= self.tracker_frames else "tracker+link"
        return "link" if self.link_frames else "tracker"


class LinkBeat:
    """Per video frame: the tracker's BeatPhase and tempo in, the BeatPhase to dance to out.

    `session` is a Link instance (`open_link`); `clock_us` reads Link's clock (microseconds), the
    time base of the whole session.
    """

    def __init__(self, session, follow: bool = False, quantum: float = QUANTUM, fps: int = 25) -> None:
        self.session = session
        self.follow = follow
        self.quantum = quantum
        self.fps = fps
        self.stats = LinkStats()
        self.reset()

    def reset(self) -> None:
        self.driver = "tracker"       # which clock drove the last frame
        self._beats = 0               # tracker beats counted, for its continuous beat position
        self._offset = 0.0            # output beat position minus the driving clock's
        self._position: float | None = None  # output beat position of the last frame
        self._period_s: float | None = None
        self._last_us: int | None = None
        self._started_us: int | None = None  # Link clock when the frame being made was started
        self._fired = False
        self._latencies_us: deque[int] = deque(maxlen=LATENCY_BEATS)  # beat frames, start to send
        self.latency_us = 0  # the output latency added to a frame's start: when it will leave

    def clock_us(self) -> int:
        return int(self.session.clock().micros())

    def process(self, tracker: BeatPhase, tracker_bpm: float) -> BeatPhase:
        """The beat for the frame being made now, as of when it will leave (see `sent`);
        `tracker_bpm` 0 = the tracker has no tempo yet."""
        self._started_us = self.clock_us()
        now = self._started_us + self.latency_us
        dt = 0.0 if self._last_us is None else max(0.0, (now - self._last_us) * 1e-6)
        self._last_us = now
        state = self.session.captureAppSessionState()
        peers = int(self.session.numPeers())
        self.stats.peers_max = max(self.stats.peers_max, peers)
        if tracker.fired:
            self._beats += 1
        tracker_position = self._beats + min(tracker.phase, 1.0 - 1e-6)
        driver = "link" if self.follow and peers > 0 else "tracker"
        if driver == "link":
            target, period = float(state.beatAtTime(now, self.quantum)), 60.0 / float(state.tempo())
        else:
            target, period = tracker_position, tracker.period_s
            if not self.follow and tracker_bpm > 0:
                self._publish(state, tracker_bpm, tracker.phase, now)
        self.stats.session_bpm = float(state.tempo())
        if driver != self.driver and self._position is not None:
            # A new clock: keep the beat position continuous, then glide onto the new grid.
            predicted = self._position + dt / (self._period_s or period)
            self._offset = predicted - target
            self.stats.switches += 1
        self.driver = driver
        whole = round(self._offset)
        self._offset = whole + (self._offset - whole) * math.exp(-dt / GLIDE_S)
        if abs(self._offset - whole) < _SETTLED:
            self._offset = float(whole)
        if driver == "link":
            self.stats.link_frames += 1
        else:
            self.stats.tracker_frames += 1
        if driver == "tracker" and self._offset == whole:
            # Settled on the tracker: its beat exactly, as without Link.
            self._position, self._period_s = tracker_position + whole, tracker.period_s
            self._fired = tracker.fired
            return tracker
        self._period_s = period if self._period_s is None else \
            period + (self._period_s - period) * math.exp(-dt / GLIDE_S)
        position = target + self._offset
        fired = False
        if self._position is not None:
            position = max(position, self._position)
            ahead = 0.5 / (self.fps * self._period_s)  # half a frame, in beats
            fired = math.floor(position + ahead) > math.floor(self._position + ahead)
        self._position = position
        self._fired = fired
        return BeatPhase(fired, position - math.floor(position), self._period_s)

    def sent(self) -> None:
        """The frame `process` last gave a beat for has left (its outputs are done): a beat
        frame's start-to-send time updates the output latency the next frames are read at."""
        if self._started_us is None:
            return
        if self._fired:
            self._latencies_us.append(self.clock_us() - self._started_us)
            # At most half a frame: reading further ahead would move beats onto the frame before.
            self.latency_us = min(int(statistics.median(self._latencies_us)), int(0.5e6 / self.fps))
        self._started_us = None

    def _publish(self, state, bpm: float, phase: float, now: int) -> None:
        """Lead: move the session's tempo and beat grid onto what the tracker hears."""
        changed = False
        if abs(float(state.tempo()) - bpm) > TEMPO_TOLERANCE_BPM:
            state.setTempo(float(bpm), now)
            self.stats.tempo_sets += 1
            changed = True
        beat = float(state.beatAtTime(now, self.quantum))
        error = (beat - phase + 0.5) % 1.0 - 0.5  # session grid minus heard grid, in beats
        if abs(error) > PHASE_TOLERANCE:
            state.forceBeatAtTime(beat - error, now, self.quantum)
            self.stats.grid_moves += 1
            changed = True
        if changed:
            self.session.commitAppSessionState(state)

    def report(self) -> dict:
        stats = self.stats
        return {"follow": self.follow, "drove": stats.driver, "link_frames": stats.link_frames,
                "tracker_frames": stats.tracker_frames, "switches": stats.switches,
                "peers_max": stats.peers_max, "session_bpm": round(stats.session_bpm, 2),
                "tempo_sets": stats.tempo_sets, "grid_moves": stats.grid_moves,
                "output_latency_ms": round(self.latency_us / 1000, 1)}

    def close(self) -> None:
        """Leave the session (peers see Choreo go at once, not after Link's timeout)."""
        self.session.enabled = False
