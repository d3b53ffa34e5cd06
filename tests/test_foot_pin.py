"""Foot pinning (realtime/dance/foot_pin.py) on a real standing pose of the shipped model: a foot
that is down and slow holds the floor while the body glides, with exact leg lengths, lets go past
its stretch limit without a jump, and leaves lifted or fast feet alone."""

from __future__ import annotations

import json

import numpy as np
import pytest

from realtime.dance import DEFAULT_MODEL
from realtime.dance.foot_pin import FootPin, bend_leg
from realtime.pose import Skeleton, decode, link_vectors

LEFT = dict(hip=11, knee=12, ankle=13, heel=14, toe=15)
RIGHT_LEG = [16, 17, 18, 19, 20]


@pytest.fixture(scope="module")
def standing() -> tuple[Skeleton, np.ndarray]:
    """The shipped model's waltz seed pose, feet on the floor."""
    meta = json.loads(DEFAULT_MODEL.with_suffix(".json").read_text())
    skeleton = Skeleton.from_dict(meta["skeleton"])
    pose = decode(np.asarray(meta["seed_poses"]["waltz"][0], np.float32)[None], skeleton)[0]
    assert pose[[13, 14, 15, 18, 19, 20], 1].min() < 0.1  # a foot is down
    return skeleton, pose


def glide(pose: np.ndarray, frames: int, step: float, lift: float = 0.0) -> np.ndarray:
    """The pose translated along +x by `step` m per frame (and raised by `lift` m)."""
    moves = np.zeros((frames, 1, 3), np.float32)
    moves[:, 0, 0] = step * np.arange(frames)
    moves[:, 0, 1] = lift
    return pose[None] + moves


def test_a_slow_foot_holds_the_floor_then_steps_after_the_body(standing):
    skeleton, pose = standing
    pin = FootPin(skeleton, max_stretch=0.15, release_decay=0.5)
    model = glide(pose, 80, 0.005)  # 12.5 cm/s: slow enough to pin
    shown = np.stack([pin.process(frame) for frame in model])
    ankle = shown[:, LEFT["ankle"]]
    # pinned from frame 1 (the first speed it can measure) until the model's ankle is 15 cm away
    held = np.abs(ankle[1:, [0, 2]] - ankle[1, [0, 2]]).max(1) < 1e-6
    release = 1 + int(np.argmin(held))
    assert held[:25].all() and 28 <= release <= 33
    np.testing.assert_allclose(ankle[1:release, 1], model[1:release, LEFT["ankle"], 1], atol=1e-6)  # height follows
    # one foot at a time: the right leg is the model's while the left holds
    np.testing.assert_array_equal(shown[:release, RIGHT_LEG], model[:release, RIGHT_LEG])
    # only the legs below the hips change, and every bone keeps its length
    body = [j for j in range(21) if j not in (12, 13, 14, 15, 17, 18, 19, 20)]
    np.testing.assert_array_equal(shown[:, body], model[:, body])
    lengths = np.linalg.norm(link_vectors(shown, skeleton), axis=-1)
    np.testing.assert_allclose(lengths, np.linalg.norm(link_vectors(model, skeleton), axis=-1), atol=1e-5)
    # the release is a quick step towards the model's foot, not a jump
    gap = np.linalg.norm(ankle - model[:, LEFT["ankle"]], axis=-1)
    after = gap[release - 1:release + 12]
    assert after[0] > 0.14 and (np.diff(after) <= 0).all() and after[-1] < 0.005
    assert np.linalg.norm(np.diff(ankle, axis=0), axis=-1).max() < 0.09


def test_lifted_or_fast_feet_are_left_alone_and_reset_forgets_the_pin(standing):
    skeleton, pose = standing
    pin = FootPin(skeleton)
    for model in (glide(pose, 30, 0.005, lift=0.2), glide(pose, 30, 0.03)):  # in the air; 75 cm/s
        pin.reset()
        np.testing.assert_array_equal(np.stack([pin.process(frame) for frame in model]), model)
    pin.reset()
    for frame in glide(pose, 10, 0.005):
        pin.process(frame)
    assert pin.pins[0] is not None
    pin.reset()
    assert pin.pins == [None, None]
    np.testing.assert_array_equal(pin.process(pose + [1.0, 0.0, 0.0]), pose + [1.0, 0.0, 0.0])


def test_leg_bending_keeps_lengths_and_stops_at_full_reach():
    hip, knee, ankle = np.array([0.0, 0.9, 0.0]), np.array([0.0, 0.5, 0.05]), np.array([0.0, 0.1, 0.0])
    new_knee, new_ankle = map(np.array, bend_leg(hip, knee, ankle, np.array([0.2, 0.15, 0.0])))
    np.testing.assert_allclose(new_ankle, [0.2, 0.15, 0.0], atol=1e-9)
    assert abs(np.linalg.norm(new_knee - hip) - np.linalg.norm(knee - hip)) < 1e-9
    assert abs(np.linalg.norm(new_ankle - new_knee) - np.linalg.norm(ankle - knee)) < 1e-9
    assert new_knee[2] > 0  # bends the way the knee pointed
    far = np.array(bend_leg(hip, knee, ankle, np.array([2.0, 0.9, 0.0]))[1])  # out of reach
    assert abs(np.linalg.norm(far - hip) - (np.linalg.norm(knee - hip) + np.linalg.norm(ankle - knee))) < 2e-3


@pytest.mark.parametrize("settings", [{"max_stretch": -0.1}, {"release_decay": 1.0}, {"contact_height": 0}])
def test_bad_settings_are_refused(standing, settings):
    with pytest.raises(ValueError, match="foot pin needs"):
        FootPin(standing[0], **settings)


def test_a_non_finite_pose_does_not_outlive_its_frame(standing):
    """The runtime restarts on a non-finite model output, but a NaN reaching the pin must not stick."""
    skeleton, pose = standing
    pin = FootPin(skeleton)
    for frame in glide(pose, 5, 0.005):
        pin.process(frame)
    assert pin.pins[0] is not None
    for joint in (13, 11):  # the pinned ankle, then the hip
        broken = pose.copy()
        broken[joint] = np.nan
        pin.process(broken)
        after = glide(pose, 3, 0.005)
        assert all(np.isfinite(pin.process(frame)).all() for frame in after)
