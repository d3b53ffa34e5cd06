"""`python -m realtime.style FILE [--model PATH]`: stream a file through the live style path.

Prints once per second of music `time_s dominant w_cha-cha w_rumba w_tango w_waltz` (the order
of `/choreo/style/weights`); `dominant` is `blend` while no style has half the weight.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from realtime.audio import AudioInputError, FileSource
from realtime.mel import MelConfig
from realtime.osc.schema import STYLES
from realtime.style.recogniser import DEFAULT_STYLE_MODEL, StyleModelError, StyleRecogniser
from realtime.style.stream import analysed_frames


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m realtime.style", description=__doc__.splitlines()[0])
    parser.add_argument("file", help="audio file (wav, flac, ogg, mp3)")
    parser.add_argument("--model", type=Path, default=DEFAULT_STYLE_MODEL, help="style model .npz (its .json beside it)")
    parser.add_argument("--fps", type=int, default=25, help="video frame rate the show runs at (default 25)")
    parser.add_argument("--duration", type=float, default=None, metavar="SECONDS", help="stop after this much music")
    args = parser.parse_args(argv)
    try:
        with FileSource(args.file, block_size=FileSource.FAST_BLOCK, realtime=False) as source:
            recogniser = StyleRecogniser(MelConfig(source.sample_rate, args.fps), STYLES, args.model)
            print("time_s dominant " + " ".join(f"w_{style}" for style in STYLES))
            for k, (mel, state) in enumerate(analysed_frames(source, args.fps, args.duration)):
                weights = recogniser.process(mel, state)
                if (k + 1) % args.fps == 0:
                    dominant = recogniser.style if weights.max() >= 0.5 else "blend"
                    print(f"{(k + 1) // args.fps} {dominant} " + " ".join(f"{w:.3f}" for w in weights),
                          flush=True)
    except (AudioInputError, StyleModelError, ValueError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # output piped into e.g. `head`
        sys.stderr.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
