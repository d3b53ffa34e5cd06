"""Offline output: PNG snapshots and mp4 video with the song muxed in (ffmpeg from imageio-ffmpeg)."""
from __future__ import annotations

import math
import os
import struct
import subprocess
import tempfile
import zlib
from collections.abc import Sequence
from pathlib import Path

import imageio_ffmpeg
import numpy as np
from tqdm import tqdm

from .camera import CameraRig
from .headless import HeadlessCanvas
from .renderer import DanceScene, SkeletonRenderer
from .style import RenderStyle
from .timeline import BeatPulse, PoseTimeline


def write_png(path: str | Path, image: np.ndarray) -> None:
    """An 8-bit RGB PNG from a top-down uint8 image [height, width, 3], with zlib and struct only."""
    image = np.ascontiguousarray(image, dtype=np.uint8)
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"write_png wants [height, width, 3] uint8, got {image.shape}")
    height, width, _ = image.shape
    rows = np.concatenate([np.zeros((height, 1), np.uint8), image.reshape(height, width * 3)], axis=1)

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    png = (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header)
           + chunk(b"IDAT", zlib.compress(rows.tobytes(), 6)) + chunk(b"IEND", b""))
    Path(path).write_bytes(png)


VIDEO_SUFFIXES = (".mp4", ".mov")  # the MP4 family: H.264 + AAC, moov atom at the front


def check_video_path(path: str | Path) -> None:
    """Fails with one line (OSError or ValueError) unless a video can be written at `path`, so a
    show that would end in a failed render is refused before it starts."""
    path = Path(path)
    if path.suffix.lower() not in VIDEO_SUFFIXES:
        raise ValueError(f"{path}: the video must be an {' or '.join(VIDEO_SUFFIXES)} file")
    if path.is_dir():
        raise ValueError(f"{path} is a folder, not a video file")
    folder = path.parent
    if not folder.is_dir():
        raise OSError(f"cannot write {path}: the folder {folder} does not exist")
    try:
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as error:
        raise OSError(f"cannot write {path}: {error.strerror}") from None
    if path.exists() and not os.access(path, os.W_OK):
        raise OSError(f"cannot write {path}: permission denied")


class Mp4Writer:
    """Pipes raw RGB frames into ffmpeg (H.264, yuv420p), muxing an audio file cut to the video."""

    def __init__(self, path: str | Path, size: tuple[int, int], fps: float,
                 audio: str | Path | None = None, duration_s: float | None = None, crf: int = 20) -> None:
        width, height = size
        if width % 2 or height % 2:
            raise ValueError(f"mp4 (yuv420p) needs an even frame size, got {width}x{height}")
        self.size = size
        self.frames = 0
        command = [imageio_ffmpeg.get_ffmpeg_exe(), "-y", "-loglevel", "error",
                   "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{width}x{height}", "-r", f"{fps}",
                   "-i", "pipe:0"]
        if audio is not None:
            command += ["-i", str(audio), "-map", "0:v:0", "-map", "1:a:0", "-c:a", "aac", "-b:a", "160k"]
        if duration_s is not None:
            command += ["-t", f"{duration_s:.6f}"]
        command += ["-c:v", "libx264", "-preset", "veryfast", "-crf", str(crf), "-pix_fmt", "yuv420p",
                    "-movflags", "+faststart", str(path)]
        self._process = subprocess.Popen(command, stdin=subprocess.PIPE, stderr=subprocess.PIPE)
        self._failure: str | None = None

    def write(self, image: np.ndarray) -> None:
        if image.shape != (self.size[1], self.size[0], 3):
            raise ValueError(f"frame shape {image.shape} does not match video size {self.size}")
        try:
            self._process.stdin.write(np.ascontiguousarray(image, dtype=np.uint8).tobytes())
        except BrokenPipeError:
            self.close()
        self.frames += 1

    def close(self) -> None:
        """Finishes the file; raises RuntimeError with ffmpeg's message if it failed (again on
        every later call: a failed write closes the writer, and the `with` block closes it too)."""
        if self._failure is None and self._process.returncode is None:
            if self._process.stdin and not self._process.stdin.closed:
                try:
                    self._process.stdin.close()
                except BrokenPipeError:
                    pass
            stderr = self._process.stderr.read().decode(errors="replace") if self._process.stderr else ""
            if self._process.wait() != 0:
                lines = [line for line in stderr.strip().splitlines() if line.strip()]
                self._failure = f"ffmpeg failed: {lines[-1] if lines else 'exit ' + str(self._process.returncode)}"
        if self._failure is not None:
            raise RuntimeError(self._failure)

    def __enter__(self) -> Mp4Writer:
        return self

    def __exit__(self, exc_type: type | None, *exc: object) -> None:
        try:
            self.close()
        except RuntimeError:
            if exc_type is None:
                raise  # otherwise the error on its way already says it


def render_poses(poses: np.ndarray, *, size: tuple[int, int] = (1280, 720), fps: float = 25.0,
                 pose_fps: float = 25.0, beats: Sequence[float] = (), audio: str | Path | None = None,
                 out: str | Path | None = None, png: str | Path | None = None,
                 png_time: float | None = None, style: RenderStyle = RenderStyle(),
                 rig: CameraRig | None = None, progress: bool = True) -> int:
    """Renders a pose array [frames, 21, 3] to an mp4 (frame i at i / fps) and/or a PNG snapshot.

    The video lasts as long as the dance (frames / pose_fps); returns the number of video frames.
    """
    duration = len(poses) / pose_fps
    timeline = PoseTimeline.from_array(poses, pose_fps)
    with HeadlessCanvas(size) as canvas:
        renderer = SkeletonRenderer(canvas.ctx, style)
        scene = DanceScene(renderer, timeline, BeatPulse(style.pulse_decay_s, beats), rig)
        frames = 0
        if out is not None:
            count = max(1, math.floor(duration * fps + 1e-6))
            with Mp4Writer(out, size, fps, audio, duration_s=count / fps) as video:
                for index in tqdm(range(count), desc="render", unit="frame", disable=not progress):
                    scene.draw(index / fps, size)
                    video.write(canvas.read_rgb())
            frames = count
        if png is not None:
            scene.rig.reset()
            scene.draw(duration / 2 if png_time is None else png_time, size)
            write_png(png, canvas.read_rgb())
        renderer.release()
    return frames
