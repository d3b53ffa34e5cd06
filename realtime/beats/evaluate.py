"""Score the online tracker against ground-truth beats, next to raw aubio ``tempo`` on the same clips.

``python -m realtime.beats.evaluate [--data DIR] [--split valid|train|all] [--json OUT]``

mir_eval F-measure (+-70 ms), CMLt and AMLt, with the first 5 s of both reference and estimate skipped
(``mir_eval.beat.trim_beats``). Both trackers hear the audio block by block, as live.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import aubio
import mir_eval
import numpy as np

from realtime.audio import FileSource
from realtime.beats.tracker import BeatTracker, analysis_window, default_hop

BLOCK = 1024  # samples per block handed to the trackers, like a live source


def shared_root() -> Path:
    """``../shared`` next to the repository, or ``$CHOREO_SHARED``."""
    env = os.environ.get("CHOREO_SHARED")
    return Path(env) if env else Path(__file__).resolve().parents[2].parent / "shared"


def beats_dev_clips(data: Path) -> list[tuple[str, Path, Path]]:
    folder = data / "data" / "beats-dev"
    return [(p.stem, p, p.with_suffix(".beats")) for p in sorted(folder.glob("*.flac"))]


def tang_clips(data: Path, split: str) -> list[tuple[str, Path, Path]]:
    folder = data / "data" / "tang2018"
    manifest = folder / "manifest.csv"
    if not manifest.exists():
        return []
    with manifest.open() as handle:
        wanted = ("train", "valid") if split == "all" else (split,)
        rows = [r for r in csv.DictReader(handle) if r["split"] in wanted]
    return [(r["id"], folder / "audio" / f"{r['id']}.ogg", folder / "beats" / f"{r['id']}.txt") for r in rows]


def blocks(path: Path) -> Iterator[tuple[np.ndarray, int, int]]:
    """(mono float32 block, start sample, sample rate) from the live code path's file source."""
    with FileSource(path, block_size=BLOCK, realtime=False) as source:
        while (block := source.read()) is not None:
            yield block.samples, block.start, block.sample_rate


def track_file(path: Path, make: Callable[[int], BeatTracker] = BeatTracker) -> np.ndarray:
    """Online beat times (s) of our tracker on a file."""
    tracker: BeatTracker | None = None
    times: list[float] = []
    for samples, start, rate in blocks(path):
        if tracker is None:
            tracker = make(rate)
        times.extend(s.beat_sample / rate for s in tracker.process(samples, start) if s.beat)
    return np.asarray(times)


def aubio_file(path: Path) -> np.ndarray:
    """Online beat times (s) of raw ``aubio.tempo`` (default method, same hop and window as ours)."""
    times: list[float] = []
    tempo = None
    pending = np.zeros(0, np.float32)
    for samples, _, rate in blocks(path):
        if tempo is None:
            hop = default_hop(rate)
            tempo = aubio.tempo("default", analysis_window(hop), hop, rate)
        pending = np.concatenate([pending, samples])
        while pending.size >= hop:
            chunk, pending = pending[:hop], pending[hop:]
            if tempo(chunk)[0]:
                times.append(tempo.get_last() / rate)
    return np.asarray(times)


def score(reference: np.ndarray, estimate: np.ndarray) -> dict[str, float]:
    ref = mir_eval.beat.trim_beats(np.asarray(reference, float))
    est = mir_eval.beat.trim_beats(np.asarray(estimate, float))
    cmlc, cmlt, amlc, amlt = mir_eval.beat.continuity(ref, est)
    return {"F": mir_eval.beat.f_measure(ref, est), "CMLt": cmlt, "AMLt": amlt}


def evaluate_set(clips: list[tuple[str, Path, Path]], with_aubio: bool = True,
                 make: Callable[[int], BeatTracker] = BeatTracker) -> dict:
    """Per-clip and mean scores for our tracker (and raw aubio)."""
    per_clip = {}
    for name, audio, beats in clips:
        reference = np.loadtxt(beats, ndmin=1)
        entry = {"ours": score(reference, track_file(audio, make))}
        if with_aubio:
            entry["aubio"] = score(reference, aubio_file(audio))
        per_clip[name] = entry
    systems = ["ours", "aubio"] if with_aubio else ["ours"]
    mean = {s: {m: float(np.mean([c[s][m] for c in per_clip.values()])) for m in ("F", "CMLt", "AMLt")}
            for s in systems}
    return {"clips": per_clip, "mean": mean}


def markdown(results: dict[str, dict]) -> str:
    lines = ["| set | clips | system | F (±70 ms) | CMLt | AMLt |", "|---|---|---|---|---|---|"]
    for name, result in results.items():
        for system, label in (("ours", "choreo online"), ("aubio", "aubio `tempo` online")):
            if system in result["mean"]:
                m = result["mean"][system]
                lines.append(f"| {name} | {len(result['clips'])} | {label} | {m['F']:.3f} | {m['CMLt']:.3f} "
                             f"| {m['AMLt']:.3f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=shared_root(),
                        help="shared data root (default ../shared, or $CHOREO_SHARED)")
    parser.add_argument("--split", default="valid", choices=["valid", "train", "all"],
                        help="tang2018 split to score (default valid)")
    parser.add_argument("--json", type=Path, default=Path("runs/beats_eval.json"), help="where to write JSON")
    parser.add_argument("--no-aubio", action="store_true", help="skip the raw aubio baseline")
    args = parser.parse_args(argv)
    sets = {"beats-dev": beats_dev_clips(args.data),
            f"tang2018 {args.split}": tang_clips(args.data, args.split)}
    sets = {k: v for k, v in sets.items() if v}
    if not sets:
        print(f"error: no beat data under {args.data} (set --data or CHOREO_SHARED)", file=sys.stderr)
        return 2
    results = {name: evaluate_set(clips, not args.no_aubio) for name, clips in sets.items()}
    print(markdown(results))
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(results, indent=1))
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
