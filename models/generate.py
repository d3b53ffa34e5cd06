"""Dance to an audio file through exactly the live path.

`python -m models.generate AUDIO --out poses.npy [--model models/lstm_mdn.onnx --style auto|waltz|cha-cha=0.5,waltz=0.5
 --seed 0 --fps 25 --motion matched|generated --anchors bank|generated|off --temperature T]`

FileSource (realtime=False) -> the show's Engine (StreamingMel + BeatTracker -> BeatClock ->
DanceRuntime), one pose per video frame from t = 0: float32 [frames, 21, 3], metres, y up, skeleton.json joint order.
Deterministic for a given seed (the seed picks the starting pose).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from realtime.audio import AudioInputError, FileSource
from realtime.dance import DEFAULT_MODEL, DanceModelError, DanceRuntime
from realtime.engine import Engine, ShowFrame
from realtime.style import StyleModelError


class _PoseCollector:
    """Engine sink keeping the poses (up to `limit`), the frames on which a beat fired and, if
    asked, what each frame danced (the matcher's source, the style weights)."""

    def __init__(self, limit: int | None, stop, runtime: DanceRuntime, sources: list | None,
                 styles: list | None) -> None:
        self.limit, self._stop = limit, stop
        self._matcher = runtime.matcher if sources is not None else None
        self.sources, self.styles = sources, styles
        self.poses: list[np.ndarray] = []
        self.fired: list[int] = []

    def process(self, frame: ShowFrame) -> None:
        if self.limit is not None and len(self.poses) >= self.limit:
            return
        if frame.beat_index is not None:
            self.fired.append(frame.index)
        self.poses.append(frame.pose)
        if self._matcher is not None:
            self.sources.append(self._matcher.source)
        if self.styles is not None:
            self.styles.append(frame.style_weights)
        if self.limit is not None and len(self.poses) >= self.limit:
            self._stop()


def dance_to_audio(audio: str | Path, runtime: DanceRuntime, style, seed: int = 0,
                   block_size: int = FileSource.FAST_BLOCK, max_frames: int | None = None,
                   sources: list | None = None, styles: list | None = None) -> tuple[np.ndarray, list]:
    """Poses [frames, 21, 3] (pose i at i / fps) and the frames on which the online tracker fired a
    beat, danced by the show's own engine (the one pipeline), as fast as it goes. `sources`, if given, receives
    per frame the (training dance, database frame) the matcher played, and `styles` the style weights danced."""
    source = FileSource(audio, block_size=block_size, realtime=False)
    runtime.reset(seed)
    engine = Engine(source, runtime, fps=runtime.meta["fps"], style=style)
    collector = _PoseCollector(max_frames, engine.stop, runtime, sources, styles)
    engine.sinks.append(collector)
    try:
        engine.run()
    finally:
        source.close()
    if not collector.poses:
        return np.zeros((0, 21, 3), np.float32), collector.fired
    # The show's frame k is the dance as of the frame's last sample, (k + 1) / fps (live, that is
    # when it leaves); in a file's timeline pose i is at i / fps, so it is frame i - 1 (the first is
    # held). Scored at k / fps, every dance was a frame ahead of its music (its BAS peaked at -1).
    poses = np.stack(collector.poses).astype(np.float32)
    for per_frame in (sources, styles):
        if per_frame:
            per_frame[:] = per_frame[:1] + per_frame[:-1]
    return np.concatenate([poses[:1], poses[:-1]]), [k + 1 for k in collector.fired if k + 1 < len(poses)]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description="Dance to an audio file through the live path.")
    p.add_argument("audio")
    p.add_argument("--out", required=True, help="output .npy, float32 [frames, 21, 3]")
    p.add_argument("--model", default=str(DEFAULT_MODEL))
    p.add_argument("--style", default="auto",
                   help="auto (the default: the music picks it, as in the show), a style name, or a blend "
                        "like cha-cha=0.5,waltz=0.5")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--temperature", type=float, default=None,
                   help="sampling temperature of a sampling model (default: the model's own)")
    p.add_argument("--fps", type=int, default=25)
    p.add_argument("--motion", default=None, choices=["matched", "generated"],
                   help="captured motion chosen live by the matcher (default where the motion "
                        "database is shipped), or the network's own poses")
    p.add_argument("--anchors", default="bank", choices=["bank", "generated", "off"],
                   help="beat-pose anchors: snapped to real key poses (default), the raw generator "
                        "proposal, or none (ablations)")
    args = p.parse_args(argv)
    try:
        runtime = DanceRuntime(args.model, fps=args.fps, anchor_mode=args.anchors, seed=args.seed,
                               motion=args.motion,
                               temperature=args.temperature)
        poses, fired = dance_to_audio(args.audio, runtime, args.style, args.seed)
    except (DanceModelError, StyleModelError, AudioInputError, ValueError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    np.save(args.out, poses)
    print(f"wrote {args.out}: {len(poses)} frames ({len(poses) / args.fps:.1f} s), "
          f"{len(fired)} beats fired, style {args.style}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
