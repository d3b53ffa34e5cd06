"""`python -m realtime.render POSES.npy [--audio FILE] --out dance.mp4 [--png frame.png] ...`

Renders a pose file (float32 [frames, 21, 3], metres, y up) headless to an mp4 with the song muxed
in and/or a PNG snapshot; `--window` plays it in a show window instead. Bad input ends with one
error line and a non-zero exit.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from realtime.skeleton import JOINT_NAMES

from .camera import CameraRig
from .export import render_poses
from .style import RenderStyle


class InputError(ValueError):
    """A user-facing problem with the command's input."""


def load_poses(path: Path) -> np.ndarray:
    if not path.is_file():
        raise InputError(f"poses file not found: {path}")
    try:
        poses = np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as error:
        raise InputError(f"cannot read {path} as a .npy array: {error}") from None
    if poses.ndim != 3 or poses.shape[1:] != (len(JOINT_NAMES), 3) or len(poses) == 0:
        raise InputError(f"{path}: poses must be [frames, {len(JOINT_NAMES)}, 3], got shape {poses.shape}")
    if not np.issubdtype(poses.dtype, np.floating):
        raise InputError(f"{path}: poses must be floating point, got {poses.dtype}")
    bad_frames = np.flatnonzero(~np.isfinite(poses).all(axis=(1, 2)))
    if len(bad_frames):
        raise InputError(f"{path}: {len(bad_frames)} frame(s) hold NaN/inf, the first is frame {bad_frames[0]}")
    return poses.astype(np.float32)


def load_beats(path: Path) -> list[float]:
    """Beat times in seconds, one per line (blank lines and '#' comments ignored)."""
    if not path.is_file():
        raise InputError(f"beats file not found: {path}")
    beats = []
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        try:
            value = float(text.split()[0])
        except ValueError:
            raise InputError(f"{path}:{number}: not a time in seconds: {line.strip()!r}") from None
        if not np.isfinite(value):
            raise InputError(f"{path}:{number}: not a finite time: {line.strip()!r}")
        beats.append(value)
    return beats


def parse_size(text: str) -> tuple[int, int]:
    try:
        width, height = (int(part) for part in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must be WIDTHxHEIGHT, got {text!r}") from None
    if not (16 <= width <= 8192 and 16 <= height <= 8192):
        raise argparse.ArgumentTypeError(f"size must be between 16 and 8192 pixels per side, got {text!r}")
    return width, height


def positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text!r}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m realtime.render",
                                     description="Render a pose file to mp4 / PNG (headless) or a window.")
    parser.add_argument("poses", type=Path, help="float32 .npy [frames, 21, 3], metres, y up")
    parser.add_argument("--audio", type=Path, help="song to mux into the mp4 (cut to the dance)")
    parser.add_argument("--beats", type=Path, help="beat times for the pulse, seconds, one per line")
    parser.add_argument("--out", type=Path, help="mp4 to write")
    parser.add_argument("--png", type=Path, help="PNG snapshot to write")
    parser.add_argument("--png-at", type=float, metavar="SECONDS", help="snapshot time (default: mid-dance)")
    parser.add_argument("--window", action="store_true", help="play in a show window (needs a display)")
    parser.add_argument("--fps", type=positive_float, default=25.0, help="video frame rate (default 25)")
    parser.add_argument("--pose-fps", type=positive_float, default=25.0, help="pose file rate (default 25)")
    parser.add_argument("--size", type=parse_size, default=(1280, 720), help="WIDTHxHEIGHT (default 1280x720)")
    parser.add_argument("--limb-radius", type=positive_float, default=RenderStyle.limb_radius,
                        help=f"limb thickness, metres (default {RenderStyle.limb_radius})")
    parser.add_argument("--glow", type=positive_float, default=RenderStyle.glow_px,
                        help=f"halo width, pixels at 720 lines (default {RenderStyle.glow_px})")
    parser.add_argument("--camera-distance", type=positive_float, default=4.8, help="metres (default 4.8)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    return parser


def play_in_window(poses: np.ndarray, pose_fps: float, beats: list[float], style: RenderStyle,
                   size: tuple[int, int], rig: CameraRig) -> None:
    """Plays the dance once at the display rate, timed by the monotonic clock (no audio)."""
    from .renderer import DanceScene, SkeletonRenderer
    from .timeline import BeatPulse, PoseTimeline
    from .window import ShowWindow

    with ShowWindow(size) as window:
        scene = DanceScene(SkeletonRenderer(window.ctx, style), PoseTimeline.from_array(poses, pose_fps),
                           BeatPulse(style.pulse_decay_s, beats), rig)
        start = time.perf_counter()
        duration = len(poses) / pose_fps
        while not window.should_close and time.perf_counter() - start < duration:
            window.run(lambda fb_size: scene.draw(time.perf_counter() - start, fb_size), max_frames=1)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.out is None and args.png is None and not args.window:
            raise InputError("nothing to do: give --out FILE.mp4, --png FILE.png and/or --window")
        if args.out is not None and (args.size[0] % 2 or args.size[1] % 2):
            raise InputError(f"mp4 needs an even --size, got {args.size[0]}x{args.size[1]}")
        if args.audio is not None and not args.audio.is_file():
            raise InputError(f"audio file not found: {args.audio}")
        poses = load_poses(args.poses)
        beats = load_beats(args.beats) if args.beats is not None else []
        style = RenderStyle(limb_radius=args.limb_radius, glow_px=args.glow)
        rig = CameraRig(distance=args.camera_distance)
        if args.out is not None or args.png is not None:
            frames = render_poses(poses, size=args.size, fps=args.fps, pose_fps=args.pose_fps, beats=beats,
                                  audio=args.audio, out=args.out, png=args.png, png_time=args.png_at,
                                  style=style, rig=rig, progress=not args.no_progress)
            for path, what in ((args.out, f"{frames} frames"), (args.png, "snapshot")):
                if path is not None:
                    print(f"wrote {path} ({what})")
        if args.window:
            play_in_window(poses, args.pose_fps, beats, style, args.size, rig)
    except (InputError, RuntimeError, OSError) as error:
        print(f"python -m realtime.render: error: {error}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
