"""The skeleton renderer: draws the stage and a pose into whatever moderngl context it is given."""
from __future__ import annotations

import math
from importlib import resources

import moderngl
import numpy as np

from realtime.skeleton import BONES, JOINT_NAMES

from .camera import Camera, CameraRig
from .skeleton import HEAD_JOINT, PELVIS_JOINT, bone_side
from .style import RenderStyle
from .timeline import BeatPulse, PoseTimeline

# Floats per limb instance: a (3), b (3), radius (1), colour (3).
_INSTANCE_FLOATS = 10


def load_shader(name: str) -> str:
    """GLSL source shipped as package data in `shaders/`."""
    return resources.files("shaders").joinpath(name).read_text(encoding="utf-8")


def _matrix_bytes(matrix: np.ndarray) -> bytes:
    return np.ascontiguousarray(matrix.T, dtype=np.float32).tobytes()


FLOOR_RADIUS_M = 60.0


def floor_mesh(radius: float = FLOOR_RADIUS_M, segments: int = 48) -> tuple[np.ndarray, np.ndarray]:
    """A disc of floor offsets (metres) around the dancer: rings every 15-20 cm across the contact
    shadow, then geometrically sparser out to `radius` (lighting there varies slowly). Few, large
    triangles matter on a software rasteriser, where each one has a fixed set-up cost.

    Returns float32 [n, 2] offsets and uint32 [m, 3] triangles.
    """
    radii = np.concatenate([[0.15, 0.3, 0.45, 0.6, 0.8, 1.0], np.geomspace(1.3, radius, 18)])
    rings = len(radii)
    angles = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    ring_points = np.stack([np.cos(angles)[None, :] * radii[:, None],
                            np.sin(angles)[None, :] * radii[:, None]], axis=-1).reshape(-1, 2)
    offsets = np.concatenate([np.zeros((1, 2)), ring_points]).astype(np.float32)
    seg = np.arange(segments)
    nxt = (seg + 1) % segments
    triangles = [np.stack([np.zeros(segments, int), 1 + seg, 1 + nxt], axis=1)]
    for ring in range(rings - 1):
        inner, outer = 1 + ring * segments, 1 + (ring + 1) * segments
        triangles.append(np.stack([inner + seg, outer + seg, outer + nxt], axis=1))
        triangles.append(np.stack([inner + seg, outer + nxt, inner + nxt], axis=1))
    return offsets, np.concatenate(triangles).astype(np.uint32)


def ahead_ndc_y(camera: Camera, view_proj: np.ndarray, distance: float, height: float) -> float:
    """Screen height (NDC) of the point `distance` metres straight ahead of the eye at `height`."""
    eye, target = np.asarray(camera.eye), np.asarray(camera.target)
    ahead = (target - eye) * (1.0, 0.0, 1.0)
    ahead /= max(np.linalg.norm(ahead), 1e-9)
    point = eye + ahead * distance
    point[1] = height
    clip = view_proj @ np.append(point, 1.0)
    return float(clip[1] / clip[3])


class SkeletonRenderer:
    """Draws backdrop, floor grid and a skeleton (limbs as capsules, joints as discs) into the
    framebuffer currently bound in `ctx`. It creates no context and reads no clock: the caller gives
    the pose, the camera, the viewport size and the beat state for the frame.
    """

    def __init__(self, ctx: moderngl.Context, style: RenderStyle = RenderStyle(),
                 bones: tuple[tuple[int, int], ...] = BONES,
                 joint_names: tuple[str, ...] = JOINT_NAMES) -> None:
        self.ctx = ctx
        self.style = style
        self._sky = ctx.program(vertex_shader=load_shader("sky.vert.glsl"),
                                fragment_shader=load_shader("sky.frag.glsl"))
        self._floor = ctx.program(vertex_shader=load_shader("floor.vert.glsl"),
                                  fragment_shader=load_shader("floor.frag.glsl"))
        self._limb = ctx.program(vertex_shader=load_shader("limb.vert.glsl"),
                                 fragment_shader=load_shader("limb.frag.glsl"))
        self._sky_vao = ctx.vertex_array(self._sky, [])
        offsets, triangles = floor_mesh()
        self._floor_buffer = ctx.buffer(offsets.tobytes())
        self._floor_index = ctx.buffer(triangles.tobytes())
        self._floor_vao = ctx.vertex_array(self._floor, [(self._floor_buffer, "2f", "in_offset")],
                                           index_buffer=self._floor_index, index_element_size=4)

        side_color = {"left": style.left_color, "right": style.right_color, "center": style.center_color}
        joints = np.arange(len(joint_names))
        self._starts = np.concatenate([np.array([a for a, _ in bones]), joints])
        self._ends = np.concatenate([np.array([b for _, b in bones]), joints])
        joint_radius = np.where(joints == HEAD_JOINT, style.head_radius, style.joint_radius)
        self._radius = np.concatenate([np.full(len(bones), style.limb_radius), joint_radius])
        self._color = np.array([side_color[bone_side(b, joint_names)] for b in bones]
                               + [style.joint_color] * len(joint_names), dtype=np.float32)
        self._instances = np.zeros((len(self._starts), _INSTANCE_FLOATS), dtype=np.float32)
        self._instance_buffer = ctx.buffer(reserve=self._instances.nbytes, dynamic=True)
        corners = np.array([-1, -1, 1, -1, -1, 1, 1, 1], dtype=np.float32)
        self._corner_buffer = ctx.buffer(corners.tobytes())
        self._limb_vao = ctx.vertex_array(self._limb, [
            (self._corner_buffer, "2f", "in_corner"),
            (self._instance_buffer, "3f 3f 1f 3f/i", "in_a", "in_b", "in_radius", "in_color"),
        ])
        self._set_style_uniforms()

    def _set_style_uniforms(self) -> None:
        style, floor = self.style, self._floor
        self._sky["u_sky_top"].value = style.sky_top
        floor["u_floor_color"].value = style.floor_color
        floor["u_spot_color"].value = style.spot_color
        floor["u_grid_radius"].value = style.grid_radius
        floor["u_fog_distance"].value = style.fog_distance
        floor["u_grid_color"].value = style.grid_color
        floor["u_accent"].value = style.accent_color
        floor["u_grid_cell"].value = style.grid_cell
        floor["u_grid_major"].value = float(style.grid_major)
        floor["u_grid_line_px"].value = style.grid_line_px
        self._limb["u_glow_strength"].value = style.glow_strength
        self._limb["u_edge_shade"].value = style.edge_shade

    def draw(self, pose: np.ndarray | None, camera: Camera, size: tuple[int, int],
             pulse: float = 0.0, since_beat: float = math.inf) -> None:
        """One frame. `pulse` in 0..1 is the beat accent; `since_beat` (s) sizes the floor ring."""
        width, height = size
        pulse = min(max(float(pulse), 0.0), 1.0)
        view_proj = camera.view_projection(size)
        ctx = self.ctx
        ctx.viewport = (0, 0, width, height)
        ctx.disable(moderngl.DEPTH_TEST | moderngl.CULL_FACE | moderngl.BLEND)
        horizon = tuple(np.add(self.style.sky_horizon, np.multiply(self.style.accent_color, 0.05 * pulse)))
        sky = self._sky
        sky["u_horizon_y"].value = ahead_ndc_y(camera, view_proj, 1e4, camera.eye[1])
        # The floor mesh reaches FLOOR_RADIUS_M around the dancer; half that ahead of the eye is
        # inside it in every direction on screen, so the sky band can start there.
        sky["u_bottom_y"].value = ahead_ndc_y(camera, view_proj, FLOOR_RADIUS_M / 2, 0.0)
        sky["u_horizon"].value = horizon
        self._sky_vao.render(moderngl.TRIANGLE_STRIP, vertices=4)

        focus = camera.target[0::2] if pose is None else (float(pose[PELVIS_JOINT, 0]), float(pose[PELVIS_JOINT, 2]))
        floor = self._floor
        floor["u_view_proj"].write(_matrix_bytes(view_proj))
        floor["u_eye"].value = camera.eye
        floor["u_focus"].value = focus
        floor["u_horizon"].value = horizon
        floor["u_pulse"].value = pulse
        floor["u_ring_radius"].value = self.style.ring_speed * since_beat if math.isfinite(since_beat) else 0.0
        self._floor_vao.render(moderngl.TRIANGLES)
        if pose is None:
            return

        scale = height / 720.0
        limb = self._limb
        limb["u_view_proj"].write(_matrix_bytes(view_proj))
        limb["u_viewport"].value = (float(width), float(height))
        limb["u_focal_px"].value = float(camera.projection(width / height)[1, 1] * height / 2.0)
        limb["u_glow_px"].value = self.style.glow_px * scale * (1.0 + self.style.pulse_glow * pulse)
        limb["u_flash"].value = self.style.pulse_flash * pulse
        ctx.enable(moderngl.BLEND)
        ctx.blend_func = moderngl.ONE, moderngl.ONE_MINUS_SRC_ALPHA
        pose = np.asarray(pose, dtype=np.float32)
        if self.style.reflection > 0:
            self._draw_limbs(pose * np.array([1.0, -1.0, 1.0], np.float32), camera, self.style.reflection)
        self._draw_limbs(pose, camera, 1.0)
        ctx.disable(moderngl.BLEND)

    def _draw_limbs(self, pose: np.ndarray, camera: Camera, opacity: float) -> None:
        """All limbs and joints of one pose as instanced capsules, far ones first (no depth buffer:
        the anti-aliased edges and halos blend correctly only in back-to-front order)."""
        starts, ends = pose[self._starts], pose[self._ends]
        midpoints = np.concatenate([(starts + ends) * 0.5, np.ones((len(starts), 1), np.float32)], axis=1)
        back_to_front = np.argsort(midpoints @ camera.view()[2])
        instances = self._instances
        instances[:, 0:3] = starts[back_to_front]
        instances[:, 3:6] = ends[back_to_front]
        instances[:, 6] = self._radius[back_to_front]
        instances[:, 7:10] = self._color[back_to_front]
        self._instance_buffer.write(instances.tobytes())
        self._limb["u_opacity"].value = opacity
        self._limb_vao.render(moderngl.TRIANGLE_STRIP, vertices=4, instances=len(instances))

    def release(self) -> None:
        for resource in (self._limb_vao, self._floor_vao, self._sky_vao, self._instance_buffer,
                         self._corner_buffer, self._floor_buffer, self._floor_index,
                         self._limb, self._floor, self._sky):
            resource.release()


class DanceScene:
    """Ties the stages together for one render time: timeline -> pose, rig -> camera, beats -> pulse.

    The time comes from the caller's clock (the audio sample clock live, frame i / fps offline), so
    25 fps model output is drawn smoothly at any display rate.
    """

    def __init__(self, renderer: SkeletonRenderer, timeline: PoseTimeline,
                 beats: BeatPulse | None = None, rig: CameraRig | None = None) -> None:
        self.renderer = renderer
        self.timeline = timeline
        self.beats = beats if beats is not None else BeatPulse(renderer.style.pulse_decay_s)
        self.rig = rig if rig is not None else CameraRig()

    def reset(self) -> None:
        self.timeline.reset()
        self.beats.reset()
        self.rig.reset()

    def draw(self, time: float, size: tuple[int, int]) -> Camera:
        """Draws the frame at `time` seconds; returns the camera used (for projecting overlays)."""
        pose = self.timeline.process(time)
        camera = self.rig.process(pose, time) if pose is not None else self.rig.camera()
        self.renderer.draw(pose, camera, size, self.beats.pulse(time), self.beats.since_beat(time))
        return camera
