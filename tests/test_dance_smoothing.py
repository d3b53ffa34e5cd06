"""The output smoother on its own: a causal low-pass that keeps slow motion and removes shiver."""

from __future__ import annotations

import numpy as np
import pytest

from realtime.dance.smoothing import OneEuroSmoother

FPS = 25


def run(smoother: OneEuroSmoother, signal: np.ndarray) -> np.ndarray:
    return np.stack([smoother.process(frame) for frame in signal])


def sine(hz: float, frames: int = 500) -> np.ndarray:
    t = np.arange(frames) / FPS
    return np.sin(2 * np.pi * hz * t)[:, None].astype(np.float32) * np.ones((1, 64), np.float32)


def test_off_is_the_identity_and_a_still_pose_is_unchanged() -> None:
    signal = np.random.default_rng(0).normal(size=(50, 64)).astype(np.float32)
    np.testing.assert_array_equal(run(OneEuroSmoother(FPS, None), signal), signal)
    still = np.full((50, 64), 0.3, np.float32)
    np.testing.assert_allclose(run(OneEuroSmoother(FPS, 4.0), still), still, atol=1e-6)


def test_slow_motion_passes_and_frame_rate_shiver_is_cut() -> None:
    amplitude = lambda out: float(np.abs(out[100:, 0]).max())
    assert amplitude(run(OneEuroSmoother(FPS, 4.0), sine(0.5))) > 0.95
    assert amplitude(run(OneEuroSmoother(FPS, 4.0), sine(10.0))) < 0.4


def test_speed_term_follows_a_fast_move_sooner_and_reset_forgets() -> None:
    step = np.zeros((20, 64), np.float32)
    step[5:] = 1.0
    plain = run(OneEuroSmoother(FPS, 1.0), step)
    adaptive = run(OneEuroSmoother(FPS, 1.0, beta=5.0), step)
    assert adaptive[7, 0] > plain[7, 0] + 0.1  # less lag on a fast move
    smoother = OneEuroSmoother(FPS, 1.0)
    run(smoother, step)
    smoother.reset()
    np.testing.assert_array_equal(smoother.process(np.zeros(64, np.float32)), np.zeros(64, np.float32))


@pytest.mark.parametrize("settings", [{"min_cutoff_hz": 0.0}, {"min_cutoff_hz": 4.0, "beta": -1.0},
                                      {"min_cutoff_hz": 4.0, "derivative_cutoff_hz": 0.0}])
def test_bad_settings_are_refused(settings: dict) -> None:
    with pytest.raises(ValueError, match="smoothing"):
        OneEuroSmoother(FPS, **settings)
