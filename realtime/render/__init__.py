"""The stage picture: a moderngl skeleton renderer for a glfw window, headless EGL and mp4 export.

Data flow per displayed frame: PoseTimeline (model frames -> pose at render time t) and BeatPulse
(beats -> accent at t) feed SkeletonRenderer through DanceScene; t comes from the caller's clock.
"""
from .camera import Camera, CameraRig
from .export import Mp4Writer, render_poses, write_png
from .headless import HeadlessCanvas
from .renderer import DanceScene, SkeletonRenderer
from .style import RenderStyle
from .timeline import BeatPulse, PoseTimeline

__all__ = [
    "BeatPulse", "Camera", "CameraRig", "DanceScene", "HeadlessCanvas", "Mp4Writer", "PoseTimeline",
    "RenderStyle", "SkeletonRenderer", "render_poses", "write_png",
]
