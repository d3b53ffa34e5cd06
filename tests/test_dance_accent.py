"""The beat accent: a causal time warp that slows the dance into each beat and loses nothing."""

from __future__ import annotations

import math

import numpy as np
import pytest

from realtime.dance.accent import BeatAccent
from realtime.pose import FEATURES, TURN, VELOCITY

FPS, PERIOD_FRAMES = 25, 12.5


def steady(accent: BeatAccent, frames: int):
    """A dance moving at constant speed (every feature a ramp, the root walking at 1 per frame)
    on a steady 120 BPM beat; returns shown features and lags."""
    shown, lags = [], []
    for t in range(frames):
        features = np.full(FEATURES, float(t))
        features[VELOCITY], features[TURN] = 1.0, 0.5
        shown.append(accent.process(features, (t / PERIOD_FRAMES) % 1.0, PERIOD_FRAMES / FPS))
        lags.append(accent.lag_frames)
    return np.stack(shown), np.array(lags)


def test_the_dance_slows_into_each_beat_and_keeps_its_pace():
    depth = 0.3
    shown, lags = steady(BeatAccent(FPS, depth), 500)
    assert lags.min() >= 0.0 and lags.max() <= depth * PERIOD_FRAMES / math.pi + 1e-9  # causal, bounded
    speed = np.diff(shown[:, 0])[50:]           # shown frames per frame
    phase = ((np.arange(len(speed)) + 51) / PERIOD_FRAMES) % 1.0
    near_beat = (phase < 0.1) | (phase > 0.9)
    off_beat = np.abs(phase - 0.5) < 0.1
    assert speed[near_beat].mean() < 0.8 and speed[off_beat].mean() > 1.2
    np.testing.assert_allclose(speed, 1.0 - depth * np.cos(2 * np.pi * (phase - 0.5 / PERIOD_FRAMES)),
                               atol=0.03)
    assert abs(speed.mean() - 1.0) < 0.01      # one beat of dance per beat: nothing skipped or repeated
    # the root steps with shown time, so the floor travelled matches the model's
    np.testing.assert_allclose(shown[51:, VELOCITY.start], speed, atol=1e-4)  # float32 ramp
    np.testing.assert_allclose(shown[51:, TURN], 0.5 * speed, atol=1e-4)
    assert abs(shown[:, VELOCITY.start].sum() - 500) < 2


def test_depth_zero_is_off_and_reset_forgets():
    off = BeatAccent(FPS, 0.0)
    features = np.arange(FEATURES, dtype=np.float32)
    assert off.process(features, 0.3, 0.5) is features
    accent = BeatAccent(FPS, 0.5)
    steady(accent, 40)
    accent.reset()
    np.testing.assert_array_equal(accent.process(features, 0.25, 0.5), features)  # no history to show
    assert accent.lag_frames == 0.0


def test_a_jumping_phase_never_runs_time_backwards():
    accent = BeatAccent(FPS, 1.0)
    rng = np.random.default_rng(0)
    for t in range(300):
        features = np.full(FEATURES, float(t))
        features[VELOCITY] = 1.0
        out = accent.process(features, float(rng.random()), float(rng.uniform(0.2, 3.0)))
        assert 0.0 <= out[VELOCITY.start] <= 2.0 and np.isfinite(out).all()
        assert 0.0 <= accent.lag_frames <= 2.0 * FPS / math.pi + 1e-9  # period clamped at 2 s


def test_a_broken_beat_clock_holds_the_warp():
    accent = BeatAccent(FPS, 0.5)
    steady(accent, 30)
    held = accent.lag_frames
    for bad in (math.nan, math.inf):
        out = accent.process(np.ones(FEATURES), bad, bad)
        assert np.isfinite(out).all() and accent.lag_frames == held


def test_bad_depth_is_refused():
    with pytest.raises(ValueError, match="depth"):
        BeatAccent(FPS, 1.5)
