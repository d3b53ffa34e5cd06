"""Beat tracker cost: per-hop time (median / p99 µs, one core) and real-time factor on a file.

``python -m realtime.beats.bench [--quick]`` prints one JSON object; ``run(quick)`` is what
``realtime.bench`` calls.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import soundfile as sf

from realtime.audio import FileSource
from realtime.beats.evaluate import shared_root
from realtime.beats.tracker import BeatTracker

VIDEO_FPS = 25


def _music(seconds: float) -> tuple[np.ndarray, int, Path | None]:
    """A beats-dev clip when the shared data is here, else a synthetic 120 BPM click loop at 44.1 kHz."""
    clips = sorted((shared_root() / "data" / "beats-dev").glob("*.flac"))
    if clips:
        audio, rate = sf.read(str(clips[0]), dtype="float32", always_2d=True, frames=int(seconds * 44100))
        return audio.mean(axis=1).astype(np.float32), rate, clips[0]
    rate = 44100
    rng = np.random.default_rng(0)
    signal = 0.01 * rng.standard_normal(int(seconds * rate)).astype(np.float32)
    decay = np.exp(-np.arange(2000) / 300.0).astype(np.float32)
    for beat in np.arange(0.0, seconds - 0.1, 0.5):
        at = int(beat * rate)
        signal[at:at + 2000] += 0.5 * decay * rng.standard_normal(2000).astype(np.float32)
    return signal, rate, None


def run(quick: bool) -> dict:
    """Per-hop cost on ~10 s (quick) or 40 s of music, one hop per call; real-time factor of a whole file."""
    audio, rate, path = _music(10.0 if quick else 40.0)
    tracker = BeatTracker(rate)
    hop = tracker.hop
    costs = np.empty(audio.size // hop)
    for index in range(costs.size):
        start = index * hop
        t0 = time.perf_counter_ns()
        tracker.process(audio[start:start + hop], start)
        costs[index] = (time.perf_counter_ns() - t0) / 1000.0
    # real-time factor: the file read block by block through FileSource, as ``python -m realtime.beats`` does
    tracker = BeatTracker(rate)
    t0 = time.perf_counter()
    if path is not None:
        with FileSource(path, block_size=1024, realtime=False) as source:
            while (block := source.read()) is not None:
                tracker.process(block.samples, block.start)
        seconds = source.frames / rate
    else:
        for start in range(0, audio.size, 1024):
            tracker.process(audio[start:start + 1024], start)
        seconds = audio.size / rate
    elapsed = time.perf_counter() - t0
    hops_per_video_frame = rate / VIDEO_FPS / hop
    return {
        "beats_input": path.name if path else "synthetic 120 BPM clicks",
        "beats_sample_rate": rate,
        "beats_hop": hop,
        "beats_hop_us_median": round(float(np.median(costs)), 2),
        "beats_hop_us_p99": round(float(np.percentile(costs, 99)), 2),
        "beats_us_per_video_frame_median": round(float(np.median(costs)) * hops_per_video_frame, 2),
        "beats_us_per_video_frame_mean": round(float(costs.mean()) * hops_per_video_frame, 2),
        "beats_realtime_factor": round(seconds / elapsed, 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    print(json.dumps(run(parser.parse_args().quick)))


if __name__ == "__main__":
    main()
