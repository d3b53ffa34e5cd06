"""Perspective camera and the rig that follows the dancer across the floor."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .skeleton import PELVIS_JOINT


@dataclass(frozen=True)
class Camera:
    """A pinhole camera looking from `eye` at `target`, y up."""

    eye: tuple[float, float, float]
    target: tuple[float, float, float]
    fov_y_deg: float = 38.0
    near: float = 0.05
    far: float = 100.0

    def view(self) -> np.ndarray:
        eye = np.asarray(self.eye, dtype=np.float64)
        forward = np.asarray(self.target, dtype=np.float64) - eye
        forward /= np.linalg.norm(forward)
        side = np.cross(forward, (0.0, 1.0, 0.0))
        side /= np.linalg.norm(side)
        up = np.cross(side, forward)
        view = np.eye(4)
        view[0, :3], view[1, :3], view[2, :3] = side, up, -forward
        view[:3, 3] = -view[:3, :3] @ eye
        return view

    def projection(self, aspect: float) -> np.ndarray:
        focal = 1.0 / math.tan(math.radians(self.fov_y_deg) / 2.0)
        proj = np.zeros((4, 4))
        proj[0, 0] = focal / aspect
        proj[1, 1] = focal
        proj[2, 2] = (self.far + self.near) / (self.near - self.far)
        proj[2, 3] = 2.0 * self.far * self.near / (self.near - self.far)
        proj[3, 2] = -1.0
        return proj

    def view_projection(self, size: tuple[int, int]) -> np.ndarray:
        return self.projection(size[0] / size[1]) @ self.view()

    def to_image(self, points: np.ndarray, size: tuple[int, int]) -> np.ndarray:
        """Pixel positions [..., 2] of world points in a top-down image (column, row), float."""
        clip = np.concatenate([points, np.ones(points.shape[:-1] + (1,))], axis=-1) @ self.view_projection(size).T
        ndc = clip[..., :2] / clip[..., 3:4]
        width, height = size
        return np.stack([(ndc[..., 0] * 0.5 + 0.5) * width, (0.5 - ndc[..., 1] * 0.5) * height], axis=-1)


class CameraRig:
    """Keeps the dancer framed: the target follows the pelvis over the floor, smoothed.

    The follow is an exponential lag with time constant `follow_tau_s`, clamped so the target is
    never more than `max_lag_m` behind (a fast travel stays on screen). It is driven by the render
    time it is given, never by wall time; a jump backwards in time (a seek) snaps to the dancer.
    """

    def __init__(self, distance: float = 4.8, height: float = 1.75, target_height: float = 0.95,
                 yaw_deg: float = 0.0, fov_y_deg: float = 38.0, follow_tau_s: float = 0.6,
                 max_lag_m: float = 0.8) -> None:
        if distance <= 0 or follow_tau_s <= 0 or max_lag_m <= 0 or not 0 < fov_y_deg < 180:
            raise ValueError("CameraRig needs distance, follow_tau_s, max_lag_m > 0 and 0 < fov < 180")
        self.distance = distance
        self.height = height
        self.target_height = target_height
        self.yaw = math.radians(yaw_deg)
        self.fov_y_deg = fov_y_deg
        self.follow_tau_s = follow_tau_s
        self.max_lag_m = max_lag_m
        self.reset()

    def reset(self) -> None:
        self._focus: np.ndarray | None = None
        self._time = 0.0

    def process(self, pose: np.ndarray, time: float) -> Camera:
        dancer = np.asarray(pose[PELVIS_JOINT, [0, 2]], dtype=np.float64)
        if self._focus is None or time < self._time:
            self._focus = dancer.copy()
        else:
            follow = 1.0 - math.exp(-(time - self._time) / self.follow_tau_s)
            self._focus += (dancer - self._focus) * follow
            lag = dancer - self._focus
            lag_m = float(np.hypot(*lag))
            if lag_m > self.max_lag_m:
                self._focus = dancer - lag * (self.max_lag_m / lag_m)
        self._time = time
        return self.camera()

    @property
    def focus(self) -> tuple[float, float]:
        """The followed floor point (x, z); (0, 0) before the first pose."""
        return (0.0, 0.0) if self._focus is None else (float(self._focus[0]), float(self._focus[1]))

    def camera(self) -> Camera:
        fx, fz = self.focus
        horizontal = math.sqrt(max(self.distance ** 2 - (self.height - self.target_height) ** 2, 1e-6))
        eye = (fx + math.sin(self.yaw) * horizontal, self.height, fz + math.cos(self.yaw) * horizontal)
        return Camera(eye=eye, target=(fx, self.target_height, fz), fov_y_deg=self.fov_y_deg)
