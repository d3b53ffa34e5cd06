"""Dance to an audio file through exactly the live path.

`python -m models.generate AUDIO --out poses.npy [--model models/cdhc.onnx --style waltz|cha-cha=0.5,waltz=0.5
 --seed 0 --fps 25 --anchors bank|generated|off]`

FileSource (realtime=False) -> StreamingMel + BeatTracker -> BeatClock -> DanceRuntime, one pose per
video frame from t = 0: float32 [frames, 21, 3], metres, y up, skeleton.json joint order.
Deterministic for a given seed (the seed picks the starting pose).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from realtime.audio import AudioInputError, FileSource
from realtime.beats.tracker import BeatTracker
from realtime.dance import DEFAULT_MODEL, BeatClock, DanceModelError, DanceRuntime, parse_style
from realtime.mel import MelConfig, StreamingMel


def dance_to_audio(audio: str | Path, runtime: DanceRuntime, style, seed: int = 0,
                   block_size: int = 1024, max_frames: int | None = None) -> tuple[np.ndarray, list]:
    """Poses [frames, 21, 3] and the beat frames the online tracker fired."""
    source = FileSource(audio, block_size=block_size, realtime=False)
    config = MelConfig(sample_rate=source.sample_rate, fps=runtime.meta["fps"])
    mel = StreamingMel(config)
    tracker = BeatTracker(source.sample_rate)
    clock = BeatClock(source.sample_rate)
    weights = parse_style(style, runtime.styles)
    runtime.reset(seed)
    poses, fired = [], []
    while (block := source.read()) is not None:
        frames = mel.process(block.samples)
        clock.process(tracker.process(block.samples, block.start))
        for frame in frames:
            k = len(poses)
            beat = clock.frame(config.boundary(k))
            if beat.fired:
                fired.append(k)
            poses.append(runtime.step(frame, beat, weights))
            if max_frames is not None and len(poses) >= max_frames:
                return np.stack(poses), fired
    if not poses:
        return np.zeros((0, 21, 3), np.float32), fired
    return np.stack(poses).astype(np.float32), fired


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description="Dance to an audio file through the live path.")
    p.add_argument("audio")
    p.add_argument("--out", required=True, help="output .npy, float32 [frames, 21, 3]")
    p.add_argument("--model", default=str(DEFAULT_MODEL))
    p.add_argument("--style", default="waltz", help="a style name or a blend like cha-cha=0.5,waltz=0.5")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--fps", type=int, default=25)
    p.add_argument("--anchors", default="bank", choices=["bank", "generated", "off"],
                   help="beat-pose anchors: snapped to real key poses (default), the raw generator "
                        "proposal, or none (ablations)")
    args = p.parse_args(argv)
    try:
        runtime = DanceRuntime(args.model, fps=args.fps, anchor_mode=args.anchors, seed=args.seed)
        poses, fired = dance_to_audio(args.audio, runtime, args.style, args.seed)
    except (DanceModelError, AudioInputError, ValueError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    np.save(args.out, poses)
    print(f"wrote {args.out}: {len(poses)} frames ({len(poses) / args.fps:.1f} s), "
          f"{len(fired)} beats fired, style {args.style}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
