"""Beat tracker cost: per-hop time (median / p99 µs, one core) and real-time factor on a file.

``python -m realtime.beats.bench [--quick]`` prints one JSON object; ``run(quick)`` is what
``realtime.bench`` calls.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from realtime.beats.evaluate import shared_root
from realtime.beats.tracker import BeatTracker

VIDEO_FPS = 25


def _music(sample_rate: int, seconds: float) -> tuple[np.ndarray, str]:
    """A beats-dev clip when the shared data is here, else a synthetic drum loop at 120 BPM."""
    clips = sorted((shared_root() / "data" / "beats-dev").glob("*.flac"))
    if clips:
        import soundfile as sf

        audio, rate = sf.read(str(clips[0]), dtype="float32", always_2d=True, frames=int(seconds * 44100))
        if rate == sample_rate:
            return audio.mean(axis=1).astype(np.float32), clips[0].name
    rng = np.random.default_rng(0)
    signal = 0.01 * rng.standard_normal(int(seconds * sample_rate)).astype(np.float32)
    for beat in np.arange(0.0, seconds, 0.5):
        at = int(beat * sample_rate)
        signal[at:at + 2000] += np.exp(-np.arange(len(signal[at:at + 2000])) / 300.0).astype(np.float32) * 0.5
    return signal, "synthetic 120 BPM clicks"


def run(quick: bool) -> dict:
    """Time every hop of the tracker on ~10 s (quick) or ~40 s of music at 44.1 kHz, 1024-sample blocks."""
    sample_rate = 44100
    audio, name = _music(sample_rate, 10.0 if quick else 40.0)
    tracker = BeatTracker(sample_rate)
    block = 1024
    per_block: list[float] = []
    hops_per_block: list[int] = []
    started = time.perf_counter()
    for start in range(0, audio.size - block + 1, block):
        t0 = time.perf_counter_ns()
        states = tracker.process(audio[start:start + block], start)
        per_block.append((time.perf_counter_ns() - t0) / 1000.0)
        hops_per_block.append(len(states))
    elapsed = time.perf_counter() - started
    # cost per hop: blocks holding exactly one hop time one hop each (blocks of 1024 = 2 hops of 512 here)
    per_hop = np.asarray(per_block) / np.maximum(np.asarray(hops_per_block), 1)
    hop_us_median = float(np.median(per_hop))
    hops_per_video_frame = sample_rate / VIDEO_FPS / tracker.hop
    return {
        "beats_input": name,
        "beats_sample_rate": sample_rate,
        "beats_hop": tracker.hop,
        "beats_hop_us_median": round(hop_us_median, 2),
        "beats_hop_us_p99": round(float(np.percentile(per_hop, 99)), 2),
        "beats_us_per_video_frame": round(hop_us_median * hops_per_video_frame, 2),
        "beats_realtime_factor": round((audio.size / sample_rate) / elapsed, 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    print(json.dumps(run(parser.parse_args().quick)))


if __name__ == "__main__":
    main()
