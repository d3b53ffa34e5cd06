"""The dance runtime: one `step` per video frame, a short composition of stages.

    style glide -> planner (the network, realtime/dance/planner.py)
                -> matcher (captured motion chosen live, realtime/dance/matcher.py) | the planner's own pose
                -> energy -> smoothing -> beat accent -> forward kinematics -> foot pin

A mel frame, the beat phase at the end of that frame, the style weights and the energy control go
in; the pose for this frame (world metres, skeleton.json order) comes out. This class is the only
thing the live show talks to; it needs numpy and onnxruntime only.

`motion="matched"` (the default where the motion database is shipped) shows captured motion chosen
by the matcher, with the planner fed that motion and its beat proposal steering the choice;
`motion="generated"` shows the network's own poses (the purely generative path, kept for
comparison). Output stages: the metadata's "output_smoothing" (realtime/dance/smoothing.py) and
"beat_accent" (realtime/dance/accent.py) serve the generative path (a network's poses jitter, and it
never learned beat-timed motion); captured motion is smooth and its beats are warped onto the live
beats, so the matched path runs without them. The "foot_pin" (realtime/dance/foot_pin.py) holds a
planted foot on the floor in both (the matched path takes the database's gentler settings). `True` takes these defaults, `False` turns a stage off, a dict
overrides it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from realtime.dance.accent import BeatAccent
from realtime.dance.energy import EnergyScale
from realtime.dance.foot_pin import FootPin
from realtime.dance.matcher import MatchWeights, MotionMatcher
from realtime.dance.motion_db import DEFAULT_DATABASE, MotionDatabase, MotionDatabaseError, MusicSummary
from realtime.dance.planner import (ANCHOR_MODES, DanceModelError, NetworkPlanner, check_metadata,
                                    load_metadata)
from realtime.dance.smoothing import OneEuroSmoother
from realtime.mel import MelConfig
from realtime.pose import RootIntegrator, Skeleton

DEFAULT_MODEL = Path(__file__).resolve().parents[2] / "models" / "lstm_mdn.onnx"
MOTIONS = ("matched", "generated")
__all__ = ["ANCHOR_MODES", "BeatPhase", "DEFAULT_MODEL", "DanceModelError", "DanceRuntime", "MOTIONS",
           "load_metadata", "parse_style"]


@dataclass(frozen=True)
class BeatPhase:
    """Beat information at the end of one video frame."""

    fired: bool        # a beat fired during this frame: latch a new anchor
    phase: float       # 0..1 from the last beat to the next
    period_s: float    # current beat period
    downbeat: bool = False  # the beat that fired is the first of a bar
    bar_position: int = 1   # 1..meter: the latest beat's place in the bar
    meter: int = 4          # beats per bar (3 or 4)


def parse_style(spec: str | dict | np.ndarray | None, styles: list[str]) -> np.ndarray:
    """'waltz', 'cha-cha=0.5,waltz=0.5', a {name: weight} dict or a weight vector -> weights (sum 1)."""
    if spec is None or (isinstance(spec, str) and not spec.strip()):
        weights = np.ones(len(styles))
    elif isinstance(spec, np.ndarray) or isinstance(spec, (list, tuple)):
        weights = np.asarray(spec, dtype=np.float64)
        if weights.shape != (len(styles),):
            raise ValueError(f"style weights need {len(styles)} values ({', '.join(styles)})")
    else:
        if isinstance(spec, str):
            pairs = {}
            for part in spec.split(","):
                name, _, value = part.partition("=")
                try:
                    pairs[name.strip()] = float(value) if value else 1.0
                except ValueError:
                    raise ValueError(f"bad style weight {part!r} (use name=weight)") from None
            spec = pairs
        unknown = [name for name in spec if name not in styles]
        if unknown:
            raise ValueError(f"unknown style {unknown[0]!r}; known: {', '.join(styles)}")
        weights = np.array([float(spec.get(name, 0.0)) for name in styles])
    if not np.all(np.isfinite(weights)) or np.any(weights < 0) or not weights.max() > 0:
        raise ValueError("style weights must be finite, >= 0 and not all zero")
    weights = weights / weights.max()  # first, so that weights near the float limit cannot overflow
    return (weights / weights.sum()).astype(np.float32)


def _stage_settings(setting: bool | dict, default: dict | None, name: str) -> dict | None:
    """True -> the default settings, False -> off (None), a dict -> itself."""
    if setting is True:
        return default or None
    if setting is False or setting is None:
        return None
    if not isinstance(setting, dict):
        raise ValueError(f"{name} must be True, False or a dict of settings")
    return setting


class DanceRuntime:
    """Streaming dancer: `step` once per video frame, `reset` between songs."""

    STYLE_FADE_FRAMES = 6  # style changes glide: 95 % of the way in 18 frames (0.7 s at 25 fps)

    def __init__(self, model_path: str | Path = DEFAULT_MODEL, fps: int = 25,
                 mel_config: MelConfig | None = None, joint_names: list[str] | None = None,
                 anchor_mode: str = "bank", seed: int = 0, temperature: float | None = None,
                 smooth: bool = True, stall_guard: bool = True,
                 output_smoothing: bool | dict = True, beat_accent: bool | dict = True,
                 foot_pin: bool | dict = True, motion: str | None = None,
                 database: str | Path = DEFAULT_DATABASE,
                 match_weights: MatchWeights | None = None) -> None:
        self.model_path = Path(model_path)
        self.meta = load_metadata(self.model_path)
        mel_config = mel_config or MelConfig(sample_rate=22050, fps=fps)
        check_metadata(self.meta, fps, mel_config, joint_names)
        self.skeleton = Skeleton.from_dict(self.meta["skeleton"])
        self.styles: list[str] = list(self.meta["styles"])
        if motion is None:
            motion = "matched" if Path(database).is_file() else "generated"
        if motion not in MOTIONS:
            raise ValueError(f"motion must be one of {', '.join(MOTIONS)}")
        self.motion = motion
        self.matcher: MotionMatcher | None = None
        if motion == "matched":
            try:
                db = MotionDatabase.load(database, self.skeleton)
            except MotionDatabaseError as error:
                raise DanceModelError(str(error)) from None
            if db.styles != self.styles:
                raise DanceModelError(f"motion database {database} has styles {db.styles}, the dance "
                                      f"model {self.styles}")
            self.matcher = MotionMatcher(db, self.skeleton, fps, match_weights or MatchWeights(), seed)
            self._music = MusicSummary(mel_config.n_mels)
            stall_guard = False  # fed captured motion, the planner cannot stall the show
        self.planner = NetworkPlanner(self.model_path, self.meta, fps, anchor_mode, seed, temperature,
                                      smooth, stall_guard)
        self.temperature = self.planner.temperature
        self.anchor_mode = anchor_mode
        generative = motion == "generated"
        json_name = self.model_path.with_suffix(".json").name
        stage = "output_smoothing"
        try:
            settings = _stage_settings(output_smoothing, self.meta.get(stage) if generative else None,
                                       stage)
            self._smoother = OneEuroSmoother(fps, **settings) if settings else OneEuroSmoother(fps, None)
            self.output_smoothing = settings
            stage = "beat_accent"
            settings = _stage_settings(beat_accent, self.meta.get(stage) if generative else None, stage)
            self._accent = BeatAccent(fps, **(settings or {"depth": 0.0}))
            self.beat_accent = settings if self._accent.depth else None
            stage = "foot_pin"
            settings = _stage_settings(foot_pin, self.meta.get(stage) if generative else
                                       self.matcher.db.meta.get(stage), stage)
            self._foot_pin = FootPin(self.skeleton, **settings) if settings else None
            self.foot_pin = settings
        except (TypeError, ValueError) as error:
            raise DanceModelError(f"{json_name}: bad {stage} settings ({error})") from None
        self._energy = EnergyScale()
        self._fps = fps
        self.seed = seed
        self.reset()

    # the planner's counters and state, as the show and the tests read them
    kicks = property(lambda self: self.planner.kicks)
    recoveries = property(lambda self: self.planner.recoveries)
    mixture = property(lambda self: self.planner.mixture)
    anchor_in_force = property(lambda self: self.planner.anchor_in_force)

    def reset(self, seed: int | None = None) -> None:
        """Start a new dance: the planner from a seed pose, the matcher from a new clip."""
        if seed is not None:
            self.seed = seed
        self.planner.reset(self.seed)
        if self.matcher is not None:
            self.matcher.reset(self.seed)
            self._music.reset()
        self._style: np.ndarray | None = None
        self._settled: np.ndarray | None = None
        self._integrator = RootIntegrator(self.skeleton)
        self._reset_outputs()
        self.frame = 0
        self.features = np.zeros(self.planner.proposal.shape, np.float32)
        self._phase, self._period = 0.0, 0.5

    def _reset_outputs(self) -> None:
        self._smoother.reset()
        self._accent.reset()
        self._energy.reset()
        if self._foot_pin is not None:
            self._foot_pin.reset()

    def _glide(self, style_weights) -> np.ndarray:
        """The style weights in force: a change crossfades over a few frames, never jumps."""
        target = parse_style(style_weights, self.styles) if not (
            isinstance(style_weights, np.ndarray) and style_weights.dtype == np.float32
            and style_weights.shape == (len(self.styles),)) else style_weights
        if self._style is None:
            self._style, self._settled = target.copy(), target
        elif not (target is self._settled and not target.flags.writeable) and \
                not np.array_equal(target, self._style):
            self._style += (target - self._style) / self.STYLE_FADE_FRAMES
            if np.abs(target - self._style).max() < 1e-3:
                self._style[:] = target
                self._settled = target  # the engine passes one read-only array while nothing changes
        return self._style

    def step(self, mel_frame: np.ndarray, beat: BeatPhase,
             style_weights: np.ndarray | str | dict | None = None, energy: float = 1.0) -> np.ndarray:
        """One video frame -> pose [21, 3] float32 (metres, y up, skeleton.json order).

        `energy` (0..2, 1 = as trained) chooses livelier or calmer clips (matched) and scales how far
        the output moves from its running centre (both paths)."""
        style = self._glide(style_weights)
        energy = min(max(float(energy), 0.0), 2.0)
        # a non-finite beat (a tracker fault) holds the phase and keeps the last period: the
        # matcher's cursor must never see NaN (it indexes frames with it)
        phase = float(beat.phase) if math.isfinite(beat.phase) else self._phase
        period = float(beat.period_s) if math.isfinite(beat.period_s) else self._period
        phase, period = min(max(phase, 0.0), 1.0), min(max(period, 0.2), 2.0)
        self._phase, self._period = phase, period
        fired = bool(beat.fired)
        if self.matcher is not None:
            shown = self.features if self.frame else None
            self.planner.process(mel_frame, fired, phase, period, style, shown,
                                 self.matcher.next_beat_pose if self.frame else None)
            features = self.matcher.process(fired, phase, period, style, energy,
                                            self._music.process(mel_frame), self.planner.proposal,
                                            beat.bar_position, beat.meter)
        else:
            features, restarted = self.planner.process(mel_frame, fired, phase, period, style)
            if restarted:  # a non-finite output: the dance restarts where the dancer stands
                self._integrator = RootIntegrator(self.skeleton, self._integrator.xz,
                                                  self._integrator.theta)
                self._reset_outputs()
        self.features = features
        self.frame += 1
        shown = self._energy.process(features, energy)
        shown = self._accent.process(self._smoother.process(shown), phase, period)
        world = self._integrator.process(shown)
        return world if self._foot_pin is None else self._foot_pin.process(world)
