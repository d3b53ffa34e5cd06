"""The motion matcher: plays captured dance, one beat-long clip at a time, chosen live.

A clip is the stretch of a training dance from one of its beats to the next. The matcher plays it
time-warped so that its beats land on the live tracker's beats: its cursor advances in beat units
with the tracker's phase (a clip plays at 1/TEMPO_RANGE..TEMPO_RANGE of its captured speed, a
metrical level of 1/2, 1 or 2 clip beats per live beat chosen per clip), and catches up with phase
corrections a quarter at a time, at 1/2..CATCH_UP x the nominal rate and never faster than
MAX_SPEED x the capture, instead of jumping (a rate that jumps, or a level-2 clip chased at 5x, shows
as a spike of acceleration: it grows with the speed squared); a switch, and a clip played at
another level than the last, start at the place in the clip that puts its beats on the live beats
(not where the last clip left off: after the tracker changed level that was half a beat off, for
good). When a clip ends (and at once when a control changes) the next one is chosen by a cost
whose terms are in `MatchWeights`:

- continuity: the pose and velocity now against the candidate's start (feet, hands, root motion);
- continuation: a bonus for playing on the clip that follows in the same dance (fewer switches);
- planner: the network's proposed pose for the next beat against where the candidate goes;
- style: the style weights (a candidate of a style with weight 0 pays the whole term);
- music: what the music has sounded like lately against what was heard at the candidate;
- tempo: how far the clip must be warped;
- bar: a clip that starts on another beat of the bar than the live beat it starts on (where the
  tracker knows the bar and the training dance has bar annotations);
- energy: the energy control prefers livelier (> 1) or calmer (< 1) clips;
- beat: a clip whose captured dance stops on its beats less squarely than its style's clips do on
  average (much of it does not stop on them at all: a dancer hits the beat by slowing into it;
  `beat_hit` in the database);
- jitter: a seeded tie-breaker, so seeds dance differently.

The natural continuation of the clip playing is a candidate like any other (it usually wins on
continuity). Variety: a captured motion played within REUSE_WINDOW_S is not chosen again (the
data reuse motion across dances: a clip and its copies in other dances are one motion,
`beat_copy` in the database), and after MAX_VERBATIM_S of one training dance played straight the
continuation and its copies are barred. A switch is seamless by inertialization
(realtime/dance/inertialize.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from realtime.dance.inertialize import InertialOffset
from realtime.dance.motion_db import (FEATURE_DIMS, FEATURE_WEIGHTS, MATCH_FEATURES, POSE_DIMS,
                                      MotionDatabase, match_vector)
from realtime.pose import FEATURES, TURN, VELOCITY, Skeleton

TEMPO_RANGE = 1.35            # a clip plays at 0.74..1.35 x its captured speed
LEVELS = (0.5, 1.0, 2.0)      # clip beats per live beat
CATCH_UP = 2.5                # the cursor moves at most this x (and at least 1/2 x) the nominal rate
CATCH_UP_FRAMES = 4.0         # a phase correction is caught up geometrically, 1/4 of it per frame
MAX_SPEED = 1.6               # and never by playing the capture faster than this (acceleration ~ speed^2)
REUSE_WINDOW_S = 60.0
MAX_VERBATIM_S = 8.0
FIRST_CHOICES = 16            # a dance starts from one of this many best clips, picked by the seed
PLANNER_FINALISTS = 512       # the planner's exact term is priced for the clips cheapest on its estimate
GAUSS_L1_OVER_L2 = math.sqrt(2.0 / math.pi)


@dataclass(frozen=True)
class MatchWeights:
    """The weight of each cost term (ablations set one to 0)."""

    continuity: float = 1.0
    continuation: float = 0.5
    planner: float = 1.0
    style: float = 10.0
    music: float = 0.2
    tempo: float = 2.0
    bar: float = 1.0
    energy: float = 0.5
    beat: float = 0.25
    jitter: float = 0.1

    def without(self, *names: str) -> "MatchWeights":
        known = {f.name for f in fields(self)}
        unknown = set(names) - known
        if unknown:
            raise ValueError(f"unknown cost term {sorted(unknown)[0]!r} (known: {', '.join(sorted(known))})")
        return MatchWeights(**{f.name: 0.0 if f.name in names else getattr(self, f.name)
                               for f in fields(self)})


class MotionMatcher:
    """`process` once per video frame -> the pose features [64] to show (see the module doc)."""

    def __init__(self, db: MotionDatabase, skeleton: Skeleton, fps: int,
                 weights: MatchWeights = MatchWeights(), seed: int = 0,
                 halflife_s: float = 0.15) -> None:
        self.db, self.skeleton, self.fps, self.weights = db, skeleton, fps, weights
        scale = db.match_scale.astype(np.float64)
        group = np.concatenate([np.full(FEATURE_DIMS[n], FEATURE_WEIGHTS[n]) for n in MATCH_FEATURES])
        self._match_w = (group / scale ** 2).astype(np.float32)
        self._match = db.beat_match.astype(np.float32)
        self._match_sq = (self._match ** 2 * self._match_w).sum(1)
        self._music = ((db.beat_music - db.music_mean) / db.music_std).astype(np.float32)
        self._music_sq = (self._music ** 2).sum(1)
        self._next_z = ((db.beat_next_pose - db.pose_mean) / db.pose_std)[:, :POSE_DIMS].astype(np.float32)
        self._next_sq = (self._next_z ** 2).sum(1)
        self._motion = db.beat_copy.astype(np.int64)  # which captured motion each clip is
        self._log_period = np.log(np.maximum(db.beat_period, 1e-3)).astype(np.float64)
        style_hit = np.zeros(len(db.styles))  # the beat term is relative to the style's own clips:
        for s in np.unique(db.beat_style):    # cha-cha hits its beats more squarely than the rest,
            style_hit[s] = db.beat_hit[db.beat_style == s].mean()  # and a blend must not lean to it
        self._beat_miss = (style_hit[db.beat_style] - db.beat_hit).astype(np.float64)
        self._frames = db.beat_frame
        self._end = np.append(db.beat_frame[1:], db.beat_frame[-1])  # next beat (valid where has_next)
        self._dance_end = np.zeros(len(db.dance_ids), np.int64)      # last frame of each dance
        np.maximum.at(self._dance_end, db.dance_of_frame.astype(np.int64), np.arange(len(db.features)))
        self._offset = InertialOffset(FEATURES, fps, halflife_s)
        self.seed = seed
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        if seed is not None:
            self.seed = seed
        self._rng = np.random.default_rng((self.seed, 7))
        self._offset.reset()
        self._last_used = np.full(len(self._frames), -np.inf)  # per captured motion
        self.clip: int | None = None        # the beat index whose clip plays
        self._level = 1.0
        self._u = 0.0                         # position in the clip, 0..1 (clip beats)
        self._live = self._cursor = 0.0       # live beats heard / followed, cumulative
        self._phase: float | None = None
        self._run_frames = 0                  # frames of one training dance played straight
        self._out: np.ndarray | None = None
        self._out_before: np.ndarray | None = None
        self._decided_style: np.ndarray | None = None
        self._decided_energy = 1.0
        self.frame = 0
        self.switches = 0
        self.source = (-1, -1.0)              # (dance index, db frame) shown this frame

    # -- playback ---------------------------------------------------------------------------------
    def _at(self, x: float) -> np.ndarray:
        i = int(x)
        t = x - i
        f = self.db.features
        return f[i] if t < 1e-6 else (1.0 - t) * f[i] + t * f[i + 1]

    @staticmethod
    def _on_the_beat(level: float, phase: float, near: float) -> float:
        """The place in a clip at `level` whose beats fall on the live beats now (nearest `near`):
        where a newly chosen clip is entered, so no catch-up is left for after the switch."""
        grid = min(level, 1.0)                      # aligned places repeat every `grid` of a clip
        u = (phase * level) % grid
        return u + grid * (round((near - u) / grid) % round(1.0 / grid))

    def _position(self, clip: int, u: float) -> float:
        return self._frames[clip] + u * (self._end[clip] - self._frames[clip])

    def _shown(self, x: float, advance: float) -> np.ndarray:
        """Features at db frame x, root motion scaled to `advance` db frames this output frame."""
        f = self._at(x).astype(np.float64)
        f[VELOCITY] *= advance
        f[TURN] *= advance
        return f

    # -- choosing ---------------------------------------------------------------------------------
    def costs(self, style: np.ndarray, energy: float, music: np.ndarray | None,
              proposal: np.ndarray | None, period_s: float,
              natural: int | None = None, bar: int = 0,
              at_a_beat: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Cost of every clip (inf = not allowed) and the metrical level each would play at;
        `natural`, the clip that plays on without a switch, is exempt from the reuse window; a
        choice mid-beat (a control changed: `at_a_beat` False) is not priced on the beat term, as
        there continuity comes first.

        The terms are priced only for the clips allowed (tempo in range, not played lately, of a
        style with at least half the leading weight, whose style term could not be outbid
        anyway), and the planner's L1, the dearest, only for the PLANNER_FINALISTS cheapest when
        it is estimated from its L2 (one matrix product)."""
        w = self.weights
        wanted = -(self._log_period - math.log(period_s))          # log of clip beats per live beat
        octave = math.log(2.0)  # LEVELS are 1/2, 1, 2: the nearest is a rounded octave
        level = octave * np.clip(np.rint(wanted / octave), -1.0, 1.0)
        warp = np.abs(wanted - level)                                # |log playback speed|
        style = np.asarray(style, np.float64)
        style_cost = w.style * (1.0 - style / max(style.max(), 1e-9))
        allowed = self.db.has_next & (warp <= math.log(TEMPO_RANGE))
        recent = self._last_used[self._motion] > self.frame - REUSE_WINDOW_S * self.fps
        if natural is not None:
            recent[natural] = False
        for narrower in (~recent, style_cost[self.db.beat_style] <= 0.5 * w.style):
            if (allowed & narrower).any():
                allowed &= narrower
        if not allowed.any():
            allowed = self.db.has_next.copy()
        idx = np.flatnonzero(allowed)
        cost = w.tempo * warp[idx] + style_cost[self.db.beat_style[idx]]
        if w.continuity and self._out is not None:
            now = match_vector(self._out, self._out_before, self.skeleton)
            query = (self._match_w * now).astype(np.float32)  # sum_d w_d (m - now)^2, expanded:
            near = self._match_sq - 2.0 * (self._match @ query)  # one product over all clips
            cost += w.continuity * (near[idx] + float(query @ now)) / len(now)
        if w.music and music is not None:
            heard = ((music - self.db.music_mean) / self.db.music_std).astype(np.float32)
            near = self._music_sq - 2.0 * (self._music @ heard)
            cost += w.music * (near[idx] + float(heard @ heard)) / len(heard)
        if w.bar and bar:
            beat_bar = self.db.beat_bar[idx]
            cost += w.bar * ((beat_bar > 0) & (beat_bar != bar) & (level[idx] == 0.0))
        if w.energy and energy != 1.0:
            cost -= w.energy * (energy - 1.0) * self.db.beat_energy[idx]
        if w.beat and at_a_beat:
            cost += w.beat * self._beat_miss[idx]
        if w.jitter:
            cost += w.jitter * self._rng.random(len(idx))
        if w.planner and proposal is not None and np.isfinite(proposal).all():  # the dearest
            target = np.asarray(proposal[:POSE_DIMS], np.float32)  # term: exact for finalists only
            if len(idx) > PLANNER_FINALISTS:  # chosen with its cheap estimate: for Gaussian
                square = (self._next_sq - 2.0 * (self._next_z @ target))[idx] + float(target @ target)
                guess = cost + w.planner * GAUSS_L1_OVER_L2 * np.sqrt(np.maximum(square, 0.0) / POSE_DIMS)
                keep = np.argpartition(guess, PLANNER_FINALISTS)[:PLANNER_FINALISTS]  # errors,
                idx, cost = idx[keep], cost[keep]                    # mean |x| = 0.8 rms(x)
            cost = cost + w.planner * np.abs(self._next_z[idx] - target).mean(1)
        full = np.full(len(warp), np.inf)
        full[idx] = cost
        return full, np.exp(level)

    def _continuation(self, mid_clip: bool = False) -> int | None:
        """The clip that plays on without a switch: this one mid-clip, else the next in its dance."""
        if mid_clip:
            return self.clip
        nxt = None if self.clip is None else self.clip + 1
        return nxt if nxt is not None and self.db.has_next[self.clip] and \
            self.db.beat_dance[nxt] == self.db.beat_dance[self.clip] else None

    def _choose(self, style, energy, music, proposal, period_s,
                mid_clip: bool = False) -> tuple[int, float]:
        natural = self._continuation(mid_clip)
        bar = 0
        if self._bar and self._meter:  # the live beat the clip starts on: the last, or the one due
            bar = self._bar if mid_clip or self._phase < 0.5 else self._bar % self._meter + 1
        cost, levels = self.costs(style, energy, music, proposal, period_s,
                                  natural if mid_clip else None, bar, not mid_clip)
        if natural is not None:
            cost[natural] -= self.weights.continuation
        if natural is not None and self._run_frames >= (MAX_VERBATIM_S - 3 * period_s) * self.fps:
            # enough of this dance straight: bar the continuation, its neighbourhood, its copies
            x = self._frames[natural]
            same = (self.db.beat_dance == self.db.beat_dance[natural]) & \
                (np.abs(self._frames - x) < MAX_VERBATIM_S * self.fps)
            copies = self._motion == self._motion[natural]
            barred = np.where(same | copies, np.inf, cost)
            if np.isfinite(barred).any():
                cost = barred
        if self._out is None:  # the first clip: one of the best few, by the seed
            best = np.argsort(cost)[:FIRST_CHOICES]
            pick = int(self._rng.choice(best[np.isfinite(cost[best])]))
        else:
            pick = int(np.argmin(cost))
        return pick, float(levels[pick])

    def _enter(self, clip: int, level: float, u: float, advance: float, mid_clip: bool = False) -> None:
        """Switch to `clip` at position u (the old clip's motion continues into the offset)."""
        natural = clip == self._continuation(mid_clip)
        if natural and mid_clip:
            self._u = u  # the clip playing won: nothing changes
            return
        if self._out is not None and not (natural and level == self._level):  # (at another level
            # the continuation is entered on the live beat, not where the last clip left off)
            # the old motion where it is this frame (self._u: this frame's place, past the clip's
            # end into its dance if it ran out) and a frame before, against the new one's start
            old_x = min(self._position(self.clip, self._u),
                        float(self._dance_end[self.db.beat_dance[self.clip]] - 1))
            new_x = self._position(clip, u)
            new_next = min(new_x + advance, float(self._dance_end[self.db.beat_dance[clip]] - 1))
            old, new = self._shown(old_x, advance), self._shown(new_x, advance)
            self._offset.switch(old, new, old - self._shown(max(old_x - advance, 0.0), advance),
                                self._shown(new_next, advance) - new)
            self.switches += 1
        playing_on = self._continuation(mid_clip)
        playing_on = self.clip if playing_on is None else playing_on
        duplicate = self.clip is not None and not natural and \
            self._motion[clip] == self._motion[playing_on]
        if not (natural or duplicate):
            self._run_frames = 0
        self.clip, self._level, self._u = clip, level, u
        self._last_used[self._motion[clip]] = self.frame

    def process(self, fired: bool, phase: float, period_s: float, style: np.ndarray,
                energy: float = 1.0, music: np.ndarray | None = None,
                proposal: np.ndarray | None = None, bar_position: int = 0,
                meter: int = 0) -> np.ndarray:
        """One video frame: the live beat (fired, phase 0..1, period, the last beat's place in the
        bar and the meter, 0 = unknown), the style weights, the energy control, the MusicSummary
        of the music heard and the planner's proposal for the next beat (normalised pose, or
        None) -> features [64] of the pose to show."""
        period_s = min(max(period_s, 0.2), 2.0)
        self._bar, self._meter = bar_position, meter
        if self._phase is None:  # first frame: start a clip at the live phase
            self._phase = phase
            clip, level = self._choose(style, energy, music, proposal, period_s)
            self._enter(clip, level, (phase * level) % 1.0, 1.0)
            self._decided_style, self._decided_energy = np.array(style, np.float64), energy
        else:
            change = phase - self._phase  # unwrapped: a fall of over half a beat is the next beat
            self._live += change + 1.0 if change < -0.5 else change
            self._phase = phase
            nominal = 1.0 / (period_s * self.fps)
            clip_frames = self._end[self.clip] - self._frames[self.clip]
            fastest = max(min(CATCH_UP * nominal, MAX_SPEED / (self._level * clip_frames)), nominal)
            step = nominal + (self._live - self._cursor - nominal) / CATCH_UP_FRAMES
            step = min(max(step, 0.5 * nominal), fastest)
            self._cursor += step
            advance = step * self._level * clip_frames
            u = self._u + step * self._level
            changed = np.abs(np.asarray(style) - self._decided_style).sum() > 0.2 or \
                abs(energy - self._decided_energy) > 0.1
            ended = u >= 1.0 - 1e-9  # (a beat of steps summed in floating point falls short by a hair)
            if ended or changed:
                mid_clip = not ended
                self._u = u
                clip, level = self._choose(style, energy, music, proposal, period_s, mid_clip)
                entry = u if mid_clip else (u - 1.0) * level / self._level
                if clip != self._continuation(mid_clip) or level != self._level:
                    entry = self._on_the_beat(level, phase, entry)  # a switch, or a new level:
                    self._cursor = self._live                       # enter on the live beat
                self._enter(clip, level, entry, advance, mid_clip)
                self._decided_style, self._decided_energy = np.array(style, np.float64), energy
            else:
                self._u = u
        x = self._position(self.clip, min(self._u, 1.0))
        advance = 1.0 if self._out is None else \
            self._level * (self._end[self.clip] - self._frames[self.clip]) / (period_s * self.fps)
        out = self._offset.process(self._shown(x, advance))
        self._out_before = out if self._out is None else self._out
        self._out = out
        self._run_frames += 1
        self.frame += 1
        self.source = (int(self.db.beat_dance[self.clip]), x)
        return out.astype(np.float32)

    @property
    def next_beat_pose(self) -> np.ndarray:
        """The normalised pose the playing clip reaches at its next beat (the planner's anchor)."""
        return ((self.db.beat_next_pose[self.clip] - self.db.pose_mean) / self.db.pose_std) \
            if self.clip is not None else np.zeros(FEATURES, np.float32)
