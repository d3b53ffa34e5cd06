"""Style recogniser cost per video frame: `python -m realtime.style.bench [FILE] [--seconds S]`.

Streams FILE (default: the synthesised demo groove) through the analysis front, then times
`StyleRecogniser.process` alone on each frame; prints one JSON object (microseconds).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from realtime.audio import FileSource
from realtime.groove import demo_groove_wav
from realtime.mel import MelConfig
from realtime.osc.schema import STYLES
from realtime.style.recogniser import StyleRecogniser
from realtime.style.stream import analysed_frames


def run(path: str | None = None, seconds: float = 120.0, fps: int = 25) -> dict:
    audio = path if path is not None else demo_groove_wav(44100, seconds, 0)
    with FileSource(audio, block_size=FileSource.FAST_BLOCK, realtime=False) as source:
        frames = list(analysed_frames(source, fps, seconds))
        recogniser = StyleRecogniser(MelConfig(source.sample_rate, fps), STYLES)
    costs = np.empty(len(frames))
    weights = None
    for k, (mel, state) in enumerate(frames):
        began = time.perf_counter()
        weights = recogniser.process(mel, state)
        costs[k] = time.perf_counter() - began
    us = costs * 1e6
    return {"input": path or "demo groove (synthesised)", "frames": len(frames), "fps": fps,
            "per_frame_us": {"mean": round(float(us.mean()), 1), "median": round(float(np.median(us)), 1),
                             "p99": round(float(np.percentile(us, 99)), 1), "max": round(float(us.max()), 1)},
            "budget_us": 50.0, "final_style": recogniser.style,
            "final_weights": dict(zip(STYLES, (round(w, 3) for w in weights.tolist())))}


if __name__ == "__main__":
    parser = argparse.ArgumentParser(prog="python -m realtime.style.bench", description=__doc__.splitlines()[0])
    parser.add_argument("file", nargs="?", default=None, help="audio file (default: the demo groove)")
    parser.add_argument("--seconds", type=float, default=120.0, help="how much of it (default 120 s)")
    args = parser.parse_args()
    print(json.dumps(run(args.file, args.seconds)))
