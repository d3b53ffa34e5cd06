"""Pose interpolation, beat pulse and the follow camera: the clock-driven stages of the renderer."""
from __future__ import annotations

import math

import numpy as np
import pytest

from realtime.render.camera import Camera, CameraRig
from realtime.render.synthetic import rest_pose, synthetic_dance
from realtime.render.timeline import BeatPulse, PoseTimeline


def test_timeline_interpolates_linearly_between_frames_and_holds_at_the_ends():
    poses = np.random.default_rng(0).normal(size=(10, 21, 3)).astype(np.float32)
    timeline = PoseTimeline.from_array(poses, fps=25.0)
    np.testing.assert_allclose(timeline.process(3 / 25), poses[3], atol=1e-6)
    np.testing.assert_allclose(timeline.process(3.25 / 25), 0.75 * poses[3] + 0.25 * poses[4], atol=1e-5)
    np.testing.assert_array_equal(timeline.process(-1.0), poses[0])
    np.testing.assert_array_equal(timeline.process(100.0), poses[-1])


def test_timeline_live_pushes_out_of_order_with_gaps_and_bounded_capacity():
    timeline = PoseTimeline(fps=10.0, capacity=3)
    assert timeline.process(0.0) is None
    a, b = np.zeros((21, 3), np.float32), np.ones((21, 3), np.float32)
    timeline.push(4, b)
    timeline.push(0, a)            # late arrival sorts in before frame 4
    np.testing.assert_allclose(timeline.process(0.1), 0.25 * b, atol=1e-6)   # gap 0..4 spanned linearly
    for index in (5, 6):
        timeline.push(index, b * index)
    assert len(timeline) == 3      # the oldest (frame 0) was dropped
    np.testing.assert_allclose(timeline.process(0.0), b)  # now holds the earliest kept frame


def test_timeline_refuses_non_finite_poses_and_keeps_the_last_good_one():
    timeline = PoseTimeline(fps=25.0)
    good = rest_pose()
    assert timeline.push(0, good)
    bad = good.copy()
    bad[3, 1] = np.nan
    assert not timeline.push(1, bad)
    assert not timeline.push(2, np.zeros((5, 2)))
    assert timeline.rejected == 2
    np.testing.assert_array_equal(timeline.process(1 / 25), good)


def test_beat_pulse_peaks_on_the_beat_and_decays():
    pulse = BeatPulse(decay_s=0.2, beats=[1.0, 2.0])
    assert pulse.pulse(0.99) == 0.0
    assert pulse.pulse(1.0) == pytest.approx(1.0)
    assert pulse.pulse(1.2) == pytest.approx(math.exp(-1.0))
    assert pulse.pulse(1.9) < 0.02 < pulse.pulse(2.05)
    live = BeatPulse(decay_s=0.2)
    assert live.since_beat(5.0) == math.inf
    live.on_beat(5.0)
    live.on_beat(float("nan"))     # ignored, not raised
    assert live.since_beat(5.5) == pytest.approx(0.5)
    live.reset()
    assert live.pulse(5.0) == 0.0


def test_camera_projects_its_target_to_the_image_centre():
    camera = Camera(eye=(1.0, 1.7, 5.0), target=(0.5, 1.0, 0.0))
    column, row = camera.to_image(np.array([camera.target]), (640, 360))[0]
    assert column == pytest.approx(320, abs=1e-6) and row == pytest.approx(180, abs=1e-6)


def test_camera_rig_follows_smoothly_and_snaps_on_seek():
    rig = CameraRig(follow_tau_s=0.5, max_lag_m=10.0)
    pose = rest_pose()
    rig.process(pose, 0.0)
    assert rig.focus == pytest.approx((0.0, 0.0))
    moved = pose + np.array([2.0, 0.0, 0.0], np.float32)
    rig.process(moved, 0.5)        # one time constant later: 1 - 1/e of the way
    assert rig.focus[0] == pytest.approx(2.0 * (1 - math.exp(-1.0)), rel=1e-6)
    rig.process(moved, 0.1)        # time went backwards: snap
    assert rig.focus[0] == pytest.approx(2.0)


def test_camera_rig_lag_is_clamped_so_a_fast_dash_stays_framed():
    rig = CameraRig(follow_tau_s=5.0, max_lag_m=0.5)
    pose = rest_pose()
    rig.process(pose, 0.0)
    rig.process(pose + np.array([3.0, 0.0, 0.0], np.float32), 0.04)
    assert rig.focus[0] == pytest.approx(2.5)


def test_synthetic_dancer_stays_in_frame_with_the_follow_camera():
    poses = synthetic_dance(250, travel_m=3.0)
    rig = CameraRig()
    for index, pose in enumerate(poses):
        pixels = rig.process(pose, index / 25).to_image(pose, (1280, 720))
        assert (pixels >= 0).all() and (pixels[:, 0] < 1280).all() and (pixels[:, 1] < 720).all(), index


def test_timeline_and_pulse_fed_from_another_thread_while_rendering_reads():
    import threading

    timeline, beats = PoseTimeline(fps=25.0, capacity=64), BeatPulse()
    frames = 3000

    def model_thread():
        for index in range(frames):
            timeline.push(index, np.full((21, 3), index, np.float32))
            if index % 12 == 0:
                beats.on_beat(index / 25)

    pusher = threading.Thread(target=model_thread)
    pusher.start()
    readings = []
    while pusher.is_alive() or not readings:
        time = len(readings) % frames / 25 + 0.02
        pose = timeline.process(time)
        beats.pulse(time)
        if pose is not None:
            readings.append(pose)
    pusher.join()
    for pose in readings:            # always one consistent, interpolated frame value
        assert np.ptp(pose) == 0 and 0 <= pose[0, 0] <= frames - 1
    assert len(timeline) == 64
