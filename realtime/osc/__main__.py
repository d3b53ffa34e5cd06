"""`python -m realtime.osc POSES.npy --to HOST:PORT ...`: replay a pose file over OSC in real time.

For patching a stage tool (TouchDesigner, Resolume, ...) without music or the model running.
`--bpm` adds a steady synthetic beat clock so beat-triggered visuals can be patched too.
"""
from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np

from realtime.osc.schema import DEFAULT_PREFIX, N_JOINTS, SCHEMAS, STYLES, BeatEvent, FeedFrame, make_schema
from realtime.osc.sender import OscFeed


def load_poses(path: Path) -> np.ndarray:
    """float32 [frames, 21, 3], finite; a ValueError with a readable reason otherwise."""
    if not path.is_file():
        raise ValueError(f"pose file not found: {path}")
    try:
        poses = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as error:
        raise ValueError(f"{path}: not a readable .npy array ({error})") from None
    if poses.ndim != 3 or poses.shape[1:] != (N_JOINTS, 3) or poses.shape[0] == 0:
        raise ValueError(f"{path}: expected poses of shape [frames, {N_JOINTS}, 3], got {list(poses.shape)}")
    if not np.issubdtype(poses.dtype, np.number) or not np.isfinite(poses).all():
        raise ValueError(f"{path}: poses must be finite numbers")
    return poses.astype(np.float32)


class BeatClock:
    """A steady metronome on the frame clock: phase, and a BeatEvent on the frame a beat starts."""

    def __init__(self, bpm: float, fps: float) -> None:
        self.bpm = bpm
        self.frames_per_beat = fps * 60.0 / bpm if bpm > 0 else 0.0

    def process(self, frame_index: int) -> tuple[float, BeatEvent | None]:
        if self.frames_per_beat <= 0:
            return 0.0, None
        position = frame_index / self.frames_per_beat
        beat = int(position)
        fired = frame_index == 0 or int((frame_index - 1) / self.frames_per_beat) != beat
        return position - beat, BeatEvent(beat, self.bpm, 1.0, beat % 4 + 1, 4) if fired else None  # 4/4 bars


def replay(poses: np.ndarray, feed: OscFeed, fps: float, loop: bool, bpm: float, style: str,
           stop: threading.Event) -> int:
    """Send poses at `fps` in real time (waiting between frames) until the end or `stop`; returns
    frames sent."""
    clock = BeatClock(bpm, fps)
    start = time.monotonic()
    unix_start = time.time()
    index = 0
    while (loop or index < len(poses)) and not stop.is_set():
        due = index / fps
        delay = start + due - time.monotonic()
        if delay > 0 and stop.wait(delay):
            break
        phase, beat = clock.process(index)
        frame = FeedFrame(index=index, time=due, pose=poses[index % len(poses)], beat=beat,
                          phase=phase, tempo=bpm, style=style)
        feed.process(frame, unix_time=unix_start + due)
        index += 1
    return index


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m realtime.osc", description=__doc__.splitlines()[0])
    parser.add_argument("poses", type=Path, help="float32 [frames, 21, 3] .npy (skeleton.json order, m, y up)")
    parser.add_argument("--to", action="append", required=True, metavar="HOST:PORT",
                        help="OSC target; repeat for several")
    parser.add_argument("--schema", choices=sorted(SCHEMAS), default="flat")
    parser.add_argument("--fps", type=float, default=25.0)
    parser.add_argument("--prefix", default=DEFAULT_PREFIX)
    parser.add_argument("--orientations", action="store_true", help="also send a quaternion per bone")
    parser.add_argument("--bpm", type=float, default=0.0, help="synthetic beat clock (0 = no beats)")
    parser.add_argument("--style", choices=STYLES, default=STYLES[0], help="style name to report")
    parser.add_argument("--loop", action="store_true", help="start over at the end until Ctrl-C")
    args = parser.parse_args(argv)
    try:
        if not 0 < args.fps <= 1000:
            raise ValueError(f"--fps must be in (0, 1000], got {args.fps}")
        if not 0 <= args.bpm <= 1000:
            raise ValueError(f"--bpm must be in [0, 1000], got {args.bpm}")
        poses = load_poses(args.poses)
        feed = OscFeed(args.to, make_schema(args.schema, args.prefix, args.orientations))
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    # Ctrl-C only sets a flag, checked between frames: an interrupt raised inside a send could
    # leave the sender's lock held and hang the close (it did, rarely, in the test of this loop).
    stop = threading.Event()
    previous = signal.signal(signal.SIGINT, lambda *_: stop.set())
    try:
        frames = replay(poses, feed, args.fps, args.loop, args.bpm, args.style, stop)
    finally:
        signal.signal(signal.SIGINT, previous)
        feed.close()
    for stats in feed.stats:
        print(f"{stats.address[0]}:{stats.address[1]}: {frames} frames, {stats.packets} packets, "
              f"{stats.bytes} bytes, {stats.errors} errors ({stats.refused} refused, {stats.dropped} dropped)"
              + (f", last: {stats.last_error}" if stats.last_error else ""), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
