"""``python -m realtime.beats FILE [--json]``: stream a file through the live beat path, print the beats.

The file is read block by block by ``realtime.audio.FileSource`` (as fast as possible) and every block goes
to ``BeatTracker.process`` exactly as a live input block would. One line per beat: its time in seconds,
or with ``--json`` one object per beat with time, bpm, confidence, downbeat (true on the first beat of a bar) and
meter (beats per bar).
"""

from __future__ import annotations

import argparse
import json
import sys

from realtime.audio import AudioInputError, FileSource
from realtime.beats.tracker import BeatModelError, BeatTracker


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m realtime.beats", description=__doc__.splitlines()[0])
    parser.add_argument("file", help="audio file (any format soundfile reads)")
    parser.add_argument("--json", action="store_true", help="one JSON object per beat: time, bpm, confidence, downbeat, meter")
    parser.add_argument("--block", type=int, default=1024, help="samples per block (default 1024)")
    args = parser.parse_args(argv)
    try:
        source = FileSource(args.file, block_size=args.block, realtime=False)
    except (AudioInputError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    with source:
        try:
            tracker = BeatTracker(source.sample_rate)
        except BeatModelError as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
        try:
            while (block := source.read()) is not None:
                for state in tracker.process(block.samples, block.start):
                    if not state.beat:
                        continue
                    time = state.beat_sample / source.sample_rate
                    if args.json:
                        print(json.dumps({"time": round(time, 4), "bpm": round(state.bpm, 2),
                                          "confidence": round(state.confidence, 3), "downbeat": state.downbeat,
                                          "meter": state.meter}))
                    else:
                        print(f"{time:.4f}")
        except AudioInputError as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
        except BrokenPipeError:  # output piped into e.g. `head`
            sys.stderr.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
