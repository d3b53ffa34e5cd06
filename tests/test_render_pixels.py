"""Headless EGL renders checked pixel by pixel against the projected skeleton."""
from __future__ import annotations

import numpy as np
import pytest

from conftest import shared_path
from realtime.render.camera import CameraRig
from realtime.render.headless import HeadlessCanvas
from realtime.render.renderer import DanceScene, SkeletonRenderer
from realtime.render.skeleton import bone_side
from realtime.render.style import RenderStyle
from realtime.render.synthetic import rest_pose
from realtime.render.timeline import BeatPulse, PoseTimeline
from realtime.skeleton import BONES, JOINT_NAMES

SIZE = (640, 360)
STYLE = RenderStyle()


@pytest.fixture(scope="module")
def canvas():
    with HeadlessCanvas(SIZE) as canvas:
        yield canvas


@pytest.fixture(scope="module")
def renderer(canvas):
    renderer = SkeletonRenderer(canvas.ctx, STYLE)
    yield renderer
    renderer.release()


def to_255(color) -> np.ndarray:
    return np.round(np.asarray(color) * 255)


def render(canvas, renderer, pose, camera, pulse=0.0, since_beat=float("inf")) -> np.ndarray:
    canvas.use()
    renderer.draw(pose, camera, SIZE, pulse, since_beat)
    return canvas.read_rgb().astype(int)


def pixel(image: np.ndarray, column_row: np.ndarray) -> np.ndarray:
    column, row = np.floor(column_row).astype(int)
    return image[row, column]


def distance_to_skeleton(pose: np.ndarray, camera) -> np.ndarray:
    """Per pixel, distance (px) to the nearest projected limb or joint axis."""
    ends = camera.to_image(pose, SIZE)
    segments = [(ends[a], ends[b]) for a, b in BONES] + [(p, p) for p in ends]
    rows, columns = np.mgrid[0:SIZE[1], 0:SIZE[0]]
    points = np.stack([columns + 0.5, rows + 0.5], axis=-1).astype(np.float64)
    nearest = np.full(SIZE[::-1], np.inf)
    for a, b in segments:
        ab = b - a
        h = np.clip(((points - a) @ ab) / max(ab @ ab, 1e-9), 0.0, 1.0)
        nearest = np.minimum(nearest, np.linalg.norm(points - a - h[..., None] * ab, axis=-1))
    return nearest


LIMBS_TO_CHECK = [("L_shoulder", "L_elbow"), ("R_shoulder", "R_elbow"), ("L_hip", "L_knee"),
                  ("R_hip", "R_knee"), ("L_knee", "L_ankle"), ("R_knee", "R_ankle"), ("L_hip", "R_hip")]


def test_limb_midpoints_have_the_colour_of_their_side(canvas, renderer):
    pose = rest_pose()
    camera = CameraRig().process(pose, 0.0)
    image = render(canvas, renderer, pose, camera)
    side_colour = {"left": STYLE.left_color, "right": STYLE.right_color, "center": STYLE.center_color}
    for start, end in LIMBS_TO_CHECK:
        bone = (JOINT_NAMES.index(start), JOINT_NAMES.index(end))
        midpoint = camera.to_image((pose[bone[0]] + pose[bone[1]])[None] / 2, SIZE)[0]
        expected = to_255(side_colour[bone_side(bone)])
        got = pixel(image, midpoint)
        assert np.abs(got - expected).max() <= 30, (start, end, got, expected)


def test_left_is_drawn_on_the_dancers_left(canvas, renderer):
    """Facing the camera, the dancer's left limbs appear on the right of the image."""
    pose = rest_pose()
    camera = CameraRig().process(pose, 0.0)
    image = render(canvas, renderer, pose, camera)
    elbow = camera.to_image(pose[[JOINT_NAMES.index("L_elbow")]], SIZE)[0]
    assert elbow[0] > SIZE[0] / 2
    upper_arm = (pose[3] + pose[4]) / 2
    got = pixel(image, camera.to_image(upper_arm[None], SIZE)[0])
    assert np.abs(got - to_255(STYLE.left_color)).max() < np.abs(got - to_255(STYLE.right_color)).max()


def test_background_far_from_the_bones_has_no_limb_colour(canvas, renderer):
    pose = rest_pose()
    camera = CameraRig().process(pose, 0.0)
    image = render(canvas, renderer, pose, camera)
    reach = STYLE.head_radius * 100 + STYLE.glow_px * SIZE[1] / 720 + 4   # head disc is the widest
    far = distance_to_skeleton(pose, camera) > reach
    assert far.mean() > 0.8
    background = image[far]
    for colour in (STYLE.left_color, STYLE.right_color, STYLE.center_color, STYLE.joint_color):
        assert np.abs(background - to_255(colour)).max(axis=1).min() > 60, colour
    assert background.mean() < 40
    near = distance_to_skeleton(pose, camera) < 1.0
    assert image[near].mean() > 4 * background.mean()


def test_beat_pulse_brightens_the_dancer_and_sends_a_ring_over_the_floor(canvas, renderer):
    pose = rest_pose()
    beat = 2.0
    scene_with_beat = DanceScene(renderer, PoseTimeline.from_array(pose[None]), BeatPulse(STYLE.pulse_decay_s, [beat]))
    scene_without = DanceScene(renderer, PoseTimeline.from_array(pose[None]), BeatPulse(STYLE.pulse_decay_s))

    def frame(scene, time):
        canvas.use()
        camera = scene.draw(time, SIZE)
        return canvas.read_rgb().astype(int), camera

    on_beat, camera = frame(scene_with_beat, beat)
    long_after, _ = frame(scene_with_beat, beat + 2.0)
    no_beat, _ = frame(scene_without, beat)
    near = distance_to_skeleton(pose, camera) < STYLE.glow_px * SIZE[1] / 720 * 2
    assert on_beat[near].mean() > no_beat[near].mean() + 10
    np.testing.assert_allclose(long_after[near].mean(), no_beat[near].mean(), atol=1.0)

    age = 0.3
    ring_frame, camera = frame(scene_with_beat, beat + age)
    plain_frame, _ = frame(scene_without, beat + age)
    radius = STYLE.ring_speed * age
    on_ring = camera.to_image(np.array([[radius, 0.0, 0.0]]), SIZE)[0]
    off_ring = camera.to_image(np.array([[radius + 0.6, 0.0, 0.0]]), SIZE)[0]
    accent = np.asarray(STYLE.accent_color)
    gain_on = (pixel(ring_frame, on_ring) - pixel(plain_frame, on_ring)) @ accent
    gain_off = (pixel(ring_frame, off_ring) - pixel(plain_frame, off_ring)) @ accent
    assert gain_on > 20 and gain_on > 5 * max(gain_off, 1)


def test_real_dance_is_framed_and_its_bones_are_drawn(canvas, renderer):
    """Mocap from the data set: every joint stays on screen as the dancer travels, and at every
    bone's midpoint the frame differs clearly from the empty stage seen by the same camera."""
    poses = np.load(shared_path("data", "tang2018", "motion", "C_1.npy"))
    scene = DanceScene(renderer, PoseTimeline.from_array(poses), BeatPulse(STYLE.pulse_decay_s))
    checked = drawn = 0
    for time in np.linspace(0, (len(poses) - 1) / 25, 6):
        canvas.use()
        camera = scene.draw(time, SIZE)
        image = canvas.read_rgb().astype(int)
        empty = render(canvas, renderer, None, camera)
        joints = camera.to_image(scene.timeline.process(time), SIZE)
        assert (joints >= 0).all() and (joints[:, 0] < SIZE[0]).all() and (joints[:, 1] < SIZE[1]).all()
        for a, b in BONES:
            midpoint = (joints[a] + joints[b]) / 2
            checked += 1
            drawn += np.abs(pixel(image, midpoint) - pixel(empty, midpoint)).max() > 60
    assert drawn / checked > 0.97, (drawn, checked)


@pytest.mark.parametrize("dance", ["C_1", "R_1", "T_2", "W_1"])
def test_follow_camera_keeps_every_joint_of_a_travelling_dance_on_screen(dance):
    poses = np.load(shared_path("data", "tang2018", "motion", f"{dance}.npy"))
    travel = np.ptp(poses[:, 0, [0, 2]], axis=0).max()
    assert travel > 1.0                  # the dancer really crosses the floor
    rig = CameraRig()
    for index, pose in enumerate(poses):
        joints = rig.process(pose, index / 25).to_image(pose, (1280, 720))
        assert (joints >= 0).all() and (joints[:, 0] < 1280).all() and (joints[:, 1] < 720).all(), index
