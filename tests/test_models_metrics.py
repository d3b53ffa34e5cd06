"""Metric sanity on real dances: FID of a set against itself is 0, a frozen pose is flagged, a
time-shifted dance loses beat alignment, fixed-skeleton output has no bone-length error."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import shared_path

from models import metrics as M
from realtime.pose import decode, encode, load_skeleton, mean_link_lengths


@pytest.fixture(scope="module")
def dances():
    out = []
    for dance in ("C_6", "R_9", "W_24", "T_2"):
        motion = np.load(shared_path("data", "tang2018", "motion", f"{dance}.npy"))
        beats = np.loadtxt(shared_path("data", "tang2018", "beats", f"{dance}.txt"))
        out.append((motion, beats))
    return out


def test_fid_of_real_against_itself_is_zero_and_against_frozen_is_large(dances):
    clips = [c for motion, _ in dances for c in M.clips(motion)]
    k = np.stack([M.kinetic_features(c) for c in clips])
    g = np.stack([M.geometric_features(c) for c in clips])
    assert M.frechet_distance(k, k) == pytest.approx(0.0, abs=1e-6)
    assert M.frechet_distance(g, g) == pytest.approx(0.0, abs=1e-6)
    frozen = [np.repeat(c[:1], len(c), 0) + np.random.default_rng(0).normal(0, 1e-3, c.shape)
              for c in clips]
    fk = np.stack([M.kinetic_features(c) for c in frozen])
    assert M.frechet_distance(fk, k) > 50.0
    assert M.diversity(fk, k) < 0.2 * M.diversity(k, k)


def test_frozen_pose_is_flagged_and_real_dance_is_not(dances):
    motion, _ = dances[0]
    assert M.freeze_rate(motion) == 0.0
    frozen = motion.copy()
    frozen[500:1000] = motion[500]
    assert 0.15 < M.freeze_rate(frozen) < 0.3  # 500 of 1931 frames
    assert M.freeze_rate(np.repeat(motion[:1], 300, 0)) == 1.0


def test_shifting_dances_against_their_beats_loses_bas(dances):
    # BAS is weak per dance (a slow rumba can score higher off the beat), so compare the means
    aligned = np.mean([M.beat_align_score(motion, beats) for motion, beats in dances])
    shifted = np.mean([M.beat_align_score(motion, M.half_beat_shift(beats)) for motion, beats in dances])
    moved = np.mean([M.beat_align_score(motion[int(round(12.5 * np.median(np.diff(beats)))):], beats)
                     for motion, beats in dances])  # the dance half a beat early
    assert shifted < 0.8 * aligned and moved < 0.8 * aligned


def test_fixed_skeleton_output_has_no_bone_error(dances):
    motion, _ = dances[0]
    skeleton = load_skeleton(shared_path("data", "tang2018", "skeleton.json"))
    skeleton = skeleton.with_lengths(mean_link_lengths([motion], skeleton))
    lengths = np.asarray(skeleton.lengths)
    assert M.bone_length_error(motion, skeleton.parents, lengths) > 0.03  # markers wobble
    fk = decode(encode(motion, skeleton), skeleton)
    assert M.bone_length_error(fk, skeleton.parents, lengths) < 1e-5


def test_pfc_and_dominant_period_on_real_dance(dances):
    motion, beats = dances[2]  # waltz: the motion repeats every 3 beats (the dataset README)
    period = M.dominant_period_beats(motion, float(np.median(np.diff(beats))))
    assert abs(period - round(period)) < 0.15 and round(period) in (3, 6)
    still = np.repeat(motion[:1], 200, 0)
    assert M.pfc(still) == 0.0 and M.pfc(motion) > 0.0


def test_limb_speed_ignores_travel_and_sees_the_body_move(dances):
    motion, _ = dances[0]
    travelling = motion + np.linspace(0.0, 100.0, len(motion))[:, None, None] * np.array([1.0, 0.0, 0.0])
    assert M.limb_speed(travelling) == pytest.approx(M.limb_speed(motion), rel=1e-4)
    assert M.mean_joint_speed(travelling).mean() > M.mean_joint_speed(motion).mean() + 0.5
    still_body = np.repeat(motion[:1], len(motion), 0) + (motion[:, :1] - motion[:1, :1])
    assert M.limb_speed(still_body) < 1e-4 < 0.1 < M.limb_speed(motion)
    assert np.isnan(M.limb_speed(motion[:1]))  # one frame has no speed: NaN, not a warning


def test_hand_speed_feet_off_floor_and_peak_acceleration(dances):
    motion, _ = dances[0]
    assert M.feet_off_floor(motion) == 0.0  # a real dancer keeps a foot down
    lifted = motion + np.array([0.0, 0.3, 0.0], np.float32)
    assert M.feet_off_floor(lifted) == 1.0
    travelled = motion + np.linspace(0, 5, len(motion))[:, None, None] * np.array([1.0, 0.0, 0.0])
    assert M.hand_speed(travelled) == pytest.approx(M.hand_speed(motion), rel=1e-4)
    assert M.hand_speed(np.repeat(motion[:1], 50, 0)) == 0.0
    popped = motion.copy()
    popped[len(motion) // 2:] += np.array([0.0, 0.0, 0.5], np.float32)  # a 0.5 m jump between two frames
    assert M.peak_acceleration(popped, percentile=100) > 5 * M.peak_acceleration(motion, percentile=100) / 2
    assert np.isnan(M.peak_acceleration(motion[:2])) and np.isnan(M.hand_speed(motion[:1]))


def test_style_matched_fid_compares_a_dance_with_real_dances_of_its_own_style():
    """A reference of two 'styles' far apart: clips of one style are far from the whole reference,
    near it once it is weighted to their mix; uniform weights change nothing."""
    rng = np.random.default_rng(0)
    a, b = rng.normal(0, 1, (200, 6)), rng.normal(4, 1, (200, 6))
    reference = np.concatenate([a, b])
    styles = np.repeat(np.eye(2), 200, axis=0)
    danced = rng.normal(0, 1, (80, 6))
    weights = M.style_matched_weights(styles, np.tile([1.0, 0.0], (80, 1)))
    assert weights[:200].min() > 0 and weights[200:].max() == 0
    plain, matched = M.frechet_distance(danced, reference), M.frechet_distance(danced, reference, weights)
    assert plain > 10 * matched and matched < 1.0
    assert M.frechet_distance(danced, reference, np.ones(400)) == pytest.approx(plain, rel=1e-9)
    mixed = M.style_matched_weights(styles, np.tile([0.5, 0.5], (80, 1)))
    assert np.allclose(mixed, 1.0)
