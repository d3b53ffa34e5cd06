"""The show engine: audio blocks in, one dancing frame per video frame out, on the audio sample clock.

source -> StreamingMel + BeatTracker -> BeatClock -> DanceRuntime -> sinks (OSC feed, recorder,
renderer timeline); in auto mode (the default) StyleRecogniser, fed the same mel frames and tracker
states, picks the style blend. Live capture and file replay (paced or as fast as possible) run this same
object; only the source differs. The engine asks its source for the samples up to the next frame
boundary, so it wakes once per video frame and does the frame in one burst (per device block, each
wake-up paid the cold-cache cost of a shared machine again). When the capture device vanishes the engine keeps dancing an idle
groove on wall time (silent features, the last tempo free-running) until the device returns.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from realtime.audio import AudioBlock, FileSource, LiveSource
from realtime.beats.tracker import BeatTracker
from realtime.dance import BeatClock, BeatPhase, DanceRuntime, parse_style
from realtime.link import LinkBeat
from realtime.mel import MelConfig, StreamingMel
from realtime.osc.control import ControlCommand, ControlListener, ControlState
from realtime.style import AUTO, StyleModelError, StyleRecogniser


@dataclass(frozen=True)
class ShowFrame:
    """Everything the outputs need about one video frame."""

    index: int
    time: float  # seconds on the sample clock at which this frame plays (index / fps)
    pose: np.ndarray  # float32 [21, 3], metres, y up, skeleton.json order
    beat_index: int | None  # running beat number if a beat fired during this frame
    bpm: float
    confidence: float
    phase: float
    style: str
    style_weights: tuple[float, ...]
    energy: float
    idle: bool  # danced without audio (device lost)
    level: float  # loudest mel band of this frame (log power): what the frame heard
    bar_position: int = 0  # with a beat: its place in the bar, 1..meter (0 = not known)
    meter: int = 0


class FrameSink(Protocol):
    def process(self, frame: ShowFrame) -> None: ...


class AudioSink(Protocol):
    """Hears every block the analysis hears (the captured audio a live `--record` muxes)."""

    def process(self, block: AudioBlock) -> None: ...


@dataclass
class EngineStats:
    """Timing and health of the show; the report and the summary read these."""

    frames: int = 0
    beats: int = 0
    idle_frames: int = 0
    deadline_misses: int = 0
    resets: int = 0
    songs: int = 0  # new-song cues (OSC or the window's N) the style recogniser took
    tempo_levels: int = 0  # tempo levels set or handed back by hand (x2 / half / auto, a new song)
    # The latest 100k frame costs (over an hour at 25 fps): bounded, so a long show stays flat.
    frame_costs_us: deque[float] = field(default_factory=lambda: deque(maxlen=100_000))
    last_bpm: float = 0.0
    sink_errors: int = 0
    # what danced when: one entry each time the dominant style (or "blend") or its source changes
    style_timeline: deque[dict] = field(default_factory=lambda: deque(maxlen=10_000))

    def cost_summary(self) -> dict:
        costs = np.asarray(self.frame_costs_us or [0.0])
        return {"frame_cost_us_median": round(float(np.median(costs)), 1),
                "frame_cost_us_p99": round(float(np.percentile(costs, 99)), 1),
                "frame_cost_us_max": round(float(costs.max()), 1)}


class Engine:
    """Drives one show. `run()` loops until the source ends or `stop()`; `process_block` is the unit."""

    def __init__(self, source: FileSource | LiveSource, runtime: DanceRuntime, *, fps: int = 25,
                 style: str | dict | None = AUTO, control: ControlListener | None = None,
                 link: LinkBeat | None = None,
                 sinks: list[FrameSink] | None = None, audio_sinks: list[AudioSink] | None = None) -> None:
        self.source = source
        self.runtime = runtime
        self.fps = fps
        self.sample_rate = source.sample_rate
        self.mel_config = MelConfig(self.sample_rate, fps)
        self.mel = StreamingMel(self.mel_config)
        self.tracker = BeatTracker(self.sample_rate)
        self.beat_clock = BeatClock(self.sample_rate)
        self.control = control
        self.state = ControlState()
        auto = style is None or (isinstance(style, str) and style.strip().lower() == AUTO)
        initial = parse_style(None if auto else style, runtime.styles)
        self.state.weights = {name: float(w) for name, w in zip(runtime.styles, initial)}
        # The recogniser listens even while a style is given by hand, so `/style/auto` hands
        # control back to a decision already made. Without a style model for this frame rate
        # only hand-given styles work.
        try:
            self.recogniser: StyleRecogniser | None = StyleRecogniser(self.mel_config, runtime.styles)
        except StyleModelError:
            if auto:
                raise
            self.recogniser = None
        self.state.auto = auto
        self._auto_weights = np.full(len(runtime.styles), 1.0 / len(runtime.styles), np.float32)
        self._auto_cached: np.ndarray | None = None
        self._style_seen: tuple[str, bool] = ("", False)
        self.state.seed = runtime.seed
        self.link = link  # Ableton Link: publishes the tracker's beat, or gives the session's
        self.state.link_follow = link is not None and link.follow
        self._seen_resets = 0
        self._seen_songs = 0
        self._commands: deque[ControlCommand] = deque()  # from this process (Engine.command), not yet applied
        self.sinks = list(sinks or [])
        self.audio_sinks = list(audio_sinks or [])
        self.stats = EngineStats()
        self._stop = threading.Event()
        self._silent_mel = np.full(self.mel_config.n_mels, np.log(self.mel_config.log_floor), np.float32)
        self._origin = 0  # sample-clock position that the analysis stages count from
        self._frame_base = 0  # output frame index of the analysis stages' frame 0
        self._expected_start: int | None = None
        self._needs_rebase = False
        self._cost_since_frame = 0.0
        self._last_bpm = 120.0
        self._idle_phase = 0.0
        self._held_pose: np.ndarray | None = None
        self._unheard: list[np.ndarray] = []  # blocks since the last frame, not yet given to the tracker
        self._style_key: tuple = ()
        self._style_cache: tuple[np.ndarray, tuple[float, ...], str] = (np.zeros(0, np.float32), (), "")

    # -- the loop --------------------------------------------------------------------------------
    def stop(self) -> None:
        self._stop.set()

    def run(self) -> EngineStats:
        period = 1.0 / self.fps
        idle_since: float | None = None
        while not self._stop.is_set():
            block = self.source.read(timeout=period, at_least=self.mel.samples_to_next_frame)
            if block is not None:
                idle_since = None
                self.process_block(block)
                continue
            if self.source.finished:
                break
            # No audio for a frame period: live device stalled or gone. Keep dancing on wall time.
            now = time.monotonic()
            if idle_since is None:
                idle_since = now
            elif now - idle_since >= period:
                idle_since += period
                self._emit_idle_frame()
        return self.stats

    # -- one block -------------------------------------------------------------------------------
    def process_block(self, block: AudioBlock) -> None:
        began = time.perf_counter()
        jumped = self._expected_start is not None and block.start != self._expected_start
        if jumped or self._needs_rebase:
            self._rebase(block.start)  # the device came back: restart the analysis there
        self._expected_start = block.end
        for sink in self.audio_sinks:
            sink.process(block)
        frames = self.mel.process(block.samples)
        if not len(frames):
            # No frame ends here, so no one reads the beat yet: the tracker hears these samples
            # with the block that completes the next frame (one call per frame, not per block).
            self._unheard.append(block.samples)
            self._cost_since_frame += time.perf_counter() - began
            return
        if self._unheard:
            self._unheard.append(block.samples)
            samples = np.concatenate(self._unheard)
            self._unheard.clear()
            self.beat_clock.process(self.tracker.process(samples, block.end - samples.size))
        else:
            self.beat_clock.process(self.tracker.process(block.samples, block.start))
        first = self.mel.frames_emitted - len(frames)
        for offset, mel_frame in enumerate(frames):
            k = first + offset
            boundary = self._origin + self.mel_config.boundary(k)
            beat = self.beat_clock.frame(boundary)
            self._emit(self._frame_base + k, mel_frame, beat, idle=False, began=began)
            began = time.perf_counter()
        self._cost_since_frame += time.perf_counter() - began

    def _rebase(self, start: int) -> None:
        self._needs_rebase = False
        self._frame_base = self.stats.frames
        self._origin = start
        self._expected_start = start
        self.mel.reset()
        self.tracker.reset()
        self.beat_clock.reset()
        self._unheard.clear()

    def _emit_idle_frame(self) -> None:
        began = time.perf_counter()
        period_s = 60.0 / self._last_bpm
        self._idle_phase += 1.0 / (self.fps * period_s)
        fired = self._idle_phase >= 1.0
        self._idle_phase %= 1.0
        beat = BeatPhase(fired, self._idle_phase, period_s)
        self._emit(self.stats.frames, self._silent_mel, beat, idle=True, began=began)
        self._needs_rebase = True  # whatever audio comes next starts a new analysis origin

    def _style(self) -> tuple[np.ndarray, tuple[float, ...], str]:
        """The blend as the runtime takes it, as the frame carries it, and the dominant style;
        rebuilt only when the weights change (building them cost a quarter of a frame's engine
        overhead). In auto mode the recogniser's weights (one read-only array until they move)."""
        if self.state.auto:
            weights = self._auto_weights
            if weights is not self._auto_cached:
                self._auto_cached = weights
                self._style_key = ()
                self._style_cache = (weights, tuple(weights.tolist()), self.runtime.styles[int(weights.argmax())])
            return self._style_cache
        key = tuple(self.state.weights.items())
        if key != self._style_key:
            blend = self.state.blend
            weights = np.array([blend[name] for name in self.runtime.styles], np.float32)
            weights.flags.writeable = False  # shared by every frame until the blend changes
            self._style_cache = (weights, tuple(weights.tolist()), self.state.style)
            self._style_key = key
            self._auto_cached = None
        return self._style_cache

    @property
    def style_blend(self) -> dict[str, float]:
        """The blend danced now, {style: weight} (the recogniser's in auto mode)."""
        if self.state.auto:
            return dict(zip(self.runtime.styles, self._auto_weights.tolist()))
        return self.state.blend

    def _note_style(self, time_s: float, style: str, style_weights: tuple[float, ...]) -> None:
        """Adds to the style timeline when the dominant style (or "blend") or its source changes."""
        label = style if max(style_weights) >= 0.5 else "blend"
        if (label, self.state.auto) != self._style_seen:
            self._style_seen = (label, self.state.auto)
            self.stats.style_timeline.append({
                "time_s": round(time_s, 2), "style": label, "source": "auto" if self.state.auto else "given",
                "weights": dict(zip(self.runtime.styles, (round(w, 3) for w in style_weights)))})

    def _emit(self, index: int, mel_frame: np.ndarray, beat: BeatPhase, idle: bool, began: float) -> None:
        self._apply_control()
        if self.recogniser is not None and not idle:
            self._auto_weights = self.recogniser.process(mel_frame, self.beat_clock.latest)
        weights, style_weights, style = self._style()
        self._note_style(index / self.fps, style, style_weights)
        if self.link is not None:
            self.link.follow = self.state.link_follow
            heard = self.beat_clock.latest
            heard_bpm = float(heard.bpm) if heard is not None and heard.confidence > 0 and not idle else 0.0
            beat = self.link.process(beat, heard_bpm)
        pose = self.runtime.step(mel_frame, beat, weights, energy=self.state.energy)
        if self.state.hold and self._held_pose is not None:
            pose = self._held_pose
        self._held_pose = pose
        tracker_state = self.beat_clock.latest
        confidence = float(tracker_state.confidence) if tracker_state is not None and not idle else 0.0
        if idle:
            bpm = self._last_bpm  # the idle groove keeps the last tempo
        elif confidence > 0.0:
            bpm = self._last_bpm = float(tracker_state.bpm)
        else:
            bpm = 0.0  # no tempo heard (yet): the feed says 0
        if self.link is not None and self.link.driver == "link":
            bpm = 60.0 / beat.period_s  # the session's tempo (as the dance glides to it)
        beat_index = None
        if beat.fired:
            self.stats.beats += 1
            beat_index = self.stats.beats
        frame = ShowFrame(index=index, time=index / self.fps, pose=pose, beat_index=beat_index,
                          bpm=bpm, confidence=confidence, phase=float(beat.phase),
                          style=style, style_weights=style_weights,
                          energy=self.state.energy, idle=idle, level=float(mel_frame.max()),
                          bar_position=0 if idle or not beat.fired else beat.bar_position,
                          meter=0 if idle or not beat.fired else beat.meter)
        for sink in self.sinks:
            try:
                sink.process(frame)
            except Exception:  # noqa: BLE001 - one broken output must not stop the show
                self.stats.sink_errors += 1
        if self.link is not None:
            self.link.sent()  # the frame has left: Link reads the next beats as of their leaving
        cost = time.perf_counter() - began + self._cost_since_frame
        self._cost_since_frame = 0.0
        self.stats.frames += 1
        self.stats.idle_frames += idle
        if bpm > 0:
            self.stats.last_bpm = bpm
        self.stats.frame_costs_us.append(cost * 1e6)
        if cost > 1.0 / self.fps:
            self.stats.deadline_misses += 1

    def command(self, command: ControlCommand) -> None:
        """A control command from this process (the window's keys, on another thread), applied at
        the next frame with those that came over OSC."""
        self._commands.append(command)

    def _apply_control(self) -> None:
        commands = self.control.poll() if self.control is not None else []
        while self._commands:
            commands.append(self._commands.popleft())
        self.state.update(commands)
        if self.state.auto and self.recogniser is None:  # no style model for this frame rate
            self.state.auto = False
            self.state.rejected += 1
        if self.state.resets != self._seen_resets or self.state.seed != self.runtime.seed:
            self._seen_resets = self.state.resets  # a reset or a new seed: start a new dance
            self.runtime.reset(seed=self.state.seed)
            self.stats.resets += 1
        if self.state.songs != self._seen_songs:
            self._seen_songs = self.state.songs  # a new song: the recogniser listens afresh
            if self.recogniser is not None:
                self.recogniser.new_song()
                self.stats.songs += 1
        for factor in self.state.tempo_requests:  # x2 / half of the tempo heard now, or auto
            if self.tracker.set_level(factor):
                self.stats.tempo_levels += 1
            else:  # no tempo yet, or out of range
                self.state.rejected += 1
        self.state.tempo_requests.clear()
