"""The energy control: scales how much the dancer moves, keeps bone lengths exact."""

import numpy as np
import pytest

from realtime.dance import DEFAULT_MODEL, BeatPhase, DanceRuntime


def _dance(energy: float, frames: int = 200) -> np.ndarray:
    runtime = DanceRuntime(DEFAULT_MODEL, fps=25)
    rng = np.random.default_rng(0)
    poses = [runtime.step(rng.normal(-3, 2, 80).astype(np.float32),
                          BeatPhase(k % 12 == 0, (k % 12) / 12, 0.48), None, energy=energy)
             for k in range(frames)]
    return np.stack(poses)


def _body_speed(poses: np.ndarray) -> float:
    body = poses - poses[:, :1]  # relative to the pelvis: limbs, not travel
    return float(np.linalg.norm(np.diff(body, axis=0), axis=2).mean() * 25)


def test_energy_scales_motion_and_keeps_bones() -> None:
    if not DEFAULT_MODEL.is_file():
        pytest.skip("no shipped model")
    calm, normal, wild = (_dance(e) for e in (0.5, 1.0, 1.8))
    assert _body_speed(calm) < 0.8 * _body_speed(normal) < 0.8 * 0.8 * _body_speed(wild)
    for poses in (calm, wild):
        thigh = np.linalg.norm(poses[:, 12] - poses[:, 11], axis=1)
        assert np.ptp(thigh) < 1e-5
