"""Score the online tracker against ground-truth beats and downbeats, next to raw aubio ``tempo``.

``python -m realtime.beats.evaluate [--data DIR] [--sets dev,gtzan,valid,train] [--json OUT]
[--peers DIR] [--wav-out DIR] [--bar-model PATH] [--tempo-model PATH] [--onset-model PATH]``

Per set: mir_eval beat F-measure (+-70 ms), CMLt and AMLt; the tempo level (the median inter-beat interval
of the estimate against the reference's: 1, x2, x1/2, x3/2, x2/3, x3, x1/3 or other) and how many clips are
at a wrong level; downbeat F-measure (+-70 ms) where the reference has downbeats, and the meter (beats per
bar) found against the annotated one. The first 5 s of reference and estimate are skipped
(``mir_eval.beat.trim_beats``). Both trackers hear the audio block by block, as live.

``--wav-out DIR`` writes every clip as 16-bit 44.1 kHz wav (what madmom's programs read) and exits;
``--peers DIR`` also scores ``DIR/<clip>.<tracker>.beats`` files written by other trackers on those wavs.
``--bar-model PATH`` uses another downbeat model (e.g. one trained with a set held out by ``train_bars``),
``--tempo-model PATH`` another tempo prior (e.g. one trained with a set held out by ``train_tempo``),
``--onset-model PATH`` another beat activation (``train_onsets``).
"""

from __future__ import annotations

import argparse
import csv
import functools
import json
import math
import os
import sys
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import aubio
import mir_eval
import numpy as np
import soundfile as sf
from scipy.signal import resample_poly

from realtime.audio import FileSource
from realtime.beats.tracker import (BarTracker, BeatTracker, OnsetActivation, TempoEstimator, analysis_window,
                                    default_hop, load_bar_model, load_onset_model, load_tempo_model)

BLOCK = 1024  # samples per block handed to the trackers, like a live source
SET_NAMES = {"dev": "beats-dev", "gtzan": "beats-gtzan", "valid": "tang2018 valid", "train": "tang2018 train"}
# tempo ratios (estimated beats per reference beat) that name a metrical level; +-8 % counts as that level
LEVELS = {"1": 1.0, "x2": 2.0, "x1/2": 0.5, "x3/2": 1.5, "x2/3": 2.0 / 3.0, "x3": 3.0, "x1/3": 1.0 / 3.0}
LEVEL_TOLERANCE = 0.08


@dataclass(frozen=True)
class Clip:
    name: str
    audio: Path
    beats: Path
    downbeats: Path | None  # None where the bars are not annotated


@dataclass(frozen=True)
class Tracked:
    """What a tracker reported on one file: beat and downbeat times (s), and the meter at each beat."""

    beats: np.ndarray
    downbeats: np.ndarray
    meters: np.ndarray


def shared_root() -> Path:
    """``../shared`` next to the repository, or ``$CHOREO_SHARED``."""
    env = os.environ.get("CHOREO_SHARED")
    return Path(env) if env else Path(__file__).resolve().parents[2].parent / "shared"


def _annotated(folder: Path, pattern: str) -> list[Clip]:
    clips = []
    for audio in sorted(folder.glob(pattern)):
        downbeats = audio.with_suffix(".downbeats")
        clips.append(Clip(audio.stem, audio, audio.with_suffix(".beats"), downbeats if downbeats.exists() else None))
    return clips


def beats_dev_clips(data: Path) -> list[Clip]:
    return _annotated(data / "data" / "beats-dev", "*.flac")


def gtzan_clips(data: Path) -> list[Clip]:
    return _annotated(data / "data" / "beats-gtzan", "*.flac")


def tang_clips(data: Path, split: str) -> list[Clip]:
    folder = data / "data" / "tang2018"
    manifest = folder / "manifest.csv"
    if not manifest.exists():
        return []
    with manifest.open() as handle:
        wanted = ("train", "valid") if split == "all" else (split,)
        rows = [r for r in csv.DictReader(handle) if r["split"] in wanted]
    clips = []
    for row in rows:
        downbeats = folder / "downbeats" / f"{row['id']}.txt"
        clips.append(Clip(row["id"], folder / "audio" / f"{row['id']}.ogg", folder / "beats" / f"{row['id']}.txt",
                          downbeats if downbeats.exists() else None))
    return clips


def set_clips(data: Path, key: str) -> list[Clip]:
    """The clips of one set by its short name (dev, gtzan, valid, train)."""
    if key == "dev":
        return beats_dev_clips(data)
    if key == "gtzan":
        return gtzan_clips(data)
    return tang_clips(data, key)


def blocks(path: Path) -> Iterator[tuple[np.ndarray, int, int]]:
    """(mono float32 block, start sample, sample rate) from the live code path's file source."""
    with FileSource(path, block_size=BLOCK, realtime=False) as source:
        while (block := source.read()) is not None:
            yield block.samples, block.start, block.sample_rate


def track_file(path: Path, make: Callable[[int], BeatTracker] = BeatTracker,
               press: tuple[float, float] | None = None) -> Tracked:
    """Online beats, downbeats and meters of our tracker on a file; `press` (seconds, factor): the
    operator's x2 / half button (`BeatTracker.set_level`) pressed then (retried until it takes)."""
    tracker: BeatTracker | None = None
    beats: list[float] = []
    downbeats: list[float] = []
    meters: list[int] = []
    pressed = press is None
    for samples, start, rate in blocks(path):
        if tracker is None:
            tracker = make(rate)
        if not pressed and start / rate >= press[0]:
            pressed = tracker.set_level(press[1])
        for state in tracker.process(samples, start):
            if state.beat:
                beats.append(state.beat_sample / rate)
                meters.append(state.meter)
                if state.downbeat:
                    downbeats.append(state.beat_sample / rate)
    return Tracked(np.asarray(beats), np.asarray(downbeats), np.asarray(meters, int))


def aubio_file(path: Path) -> Tracked:
    """Online beat times of raw ``aubio.tempo`` (default method, same hop and window as ours); no bars."""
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
    return Tracked(np.asarray(times), np.zeros(0), np.zeros(0, int))


def tempo_level(reference: np.ndarray, estimate: np.ndarray) -> str:
    """The metrical level of the estimate: its beat rate over the reference's, by median intervals."""
    if reference.size < 2 or estimate.size < 2:
        return "other"
    ratio = float(np.median(np.diff(reference)) / np.median(np.diff(estimate)))
    for name, level in LEVELS.items():
        if abs(math.log(ratio / level)) <= math.log1p(LEVEL_TOLERANCE):
            return name
    return "other"


def lock_on(reference: np.ndarray, estimate: np.ndarray, run: int = 4) -> float:
    """Seconds from the first annotated beat to the first of ``run`` estimated beats in a row that each
    match an annotated beat (+-70 ms); inf if that never happens."""
    if reference.size == 0 or estimate.size < run:
        return math.inf
    hit = np.min(np.abs(estimate[:, None] - reference[None, :]), axis=1) <= 0.07
    streak = np.convolve(hit.astype(int), np.ones(run, int), mode="valid") == run
    first = int(np.argmax(streak)) if streak.any() else -1
    return float(estimate[first] - reference[0]) if first >= 0 else math.inf


def reference_meter(beats: np.ndarray, downbeats: np.ndarray) -> int:
    """Beats per bar of an annotation: the most common count of beats between downbeats."""
    counts = np.diff(np.searchsorted(beats + 1e-3, downbeats))
    counts = counts[counts > 0]
    return int(Counter(counts.tolist()).most_common(1)[0][0]) if counts.size else 0


def score(reference: np.ndarray, tracked: Tracked, downbeats: np.ndarray | None) -> dict[str, float | str | int]:
    ref = mir_eval.beat.trim_beats(np.asarray(reference, float))
    est = mir_eval.beat.trim_beats(np.asarray(tracked.beats, float))
    cmlc, cmlt, amlc, amlt = mir_eval.beat.continuity(ref, est)
    result: dict[str, float | str | int] = {"F": mir_eval.beat.f_measure(ref, est), "CMLt": cmlt, "AMLt": amlt,
                                            "level": tempo_level(ref, est),
                                            "lock_s": lock_on(np.asarray(reference, float), np.asarray(tracked.beats, float))}
    late = np.asarray(tracked.beats) >= 5.0
    if tracked.meters.size and late.any():
        result["meter"] = int(Counter(tracked.meters[late].tolist()).most_common(1)[0][0])
    if downbeats is not None and tracked.meters.size:
        result["downbeat_F"] = mir_eval.beat.f_measure(mir_eval.beat.trim_beats(np.asarray(downbeats, float)),
                                                       mir_eval.beat.trim_beats(np.asarray(tracked.downbeats, float)))
        result["true_meter"] = reference_meter(np.asarray(reference, float), np.asarray(downbeats, float))
    return result


def peer_file(folder: Path, clip: Clip, tracker: str) -> Tracked | None:
    path = folder / f"{clip.name}.{tracker}.beats"
    if not path.exists():
        return None
    return Tracked(np.loadtxt(path, ndmin=1), np.zeros(0), np.zeros(0, int))


def summarise(per_clip: dict[str, dict], system: str) -> dict[str, float | int]:
    rows = [c[system] for c in per_clip.values() if system in c]
    mean: dict[str, float | int] = {m: float(np.mean([r[m] for r in rows])) for m in ("F", "CMLt", "AMLt")}
    mean["clips"] = len(rows)
    mean["wrong_level"] = sum(r["level"] != "1" for r in rows)
    mean["lock_s_median"] = float(np.median([r["lock_s"] for r in rows]))
    with_bars = [r for r in rows if "downbeat_F" in r]
    if with_bars:
        mean["downbeat_F"] = float(np.mean([r["downbeat_F"] for r in with_bars]))
        mean["bar_clips"] = len(with_bars)
        mean["meter_right"] = sum(r["meter"] == r["true_meter"] for r in with_bars if "meter" in r)
    return mean


def score_ours(clip: Clip, make: Callable[[int], BeatTracker] = BeatTracker) -> dict[str, float | str | int]:
    """Our tracker's scores on one clip (the tracker built by `make`, as the trainers' held-out runs vary it)."""
    downbeats = np.loadtxt(clip.downbeats, ndmin=1) if clip.downbeats else None
    return score(np.loadtxt(clip.beats, ndmin=1), track_file(clip.audio, make), downbeats)


def score_fold(clips: list[tuple[str, Clip]], fold: np.ndarray, held: int,
               make: Callable[[int], BeatTracker], scored: dict[str, dict]) -> None:
    """A cross-validation's round: each (set, clip) dealt to fold `held` scored by `make`'s tracker
    into scored[set][clip name]."""
    for (key, clip), f in zip(clips, fold):
        if f == held:
            scored.setdefault(key, {})[clip.name] = {"ours": score_ours(clip, make)}


def evaluate_set(clips: list[Clip], with_aubio: bool = True, make: Callable[[int], BeatTracker] = BeatTracker,
                 peers: Path | None = None) -> dict:
    """Per-clip and mean scores for our tracker (and raw aubio, and any peer tracker's files)."""
    per_clip: dict[str, dict] = {}
    peer_names = sorted({p.name.split(".")[-2] for p in peers.glob("*.beats")}) if peers else []
    for clip in clips:
        reference = np.loadtxt(clip.beats, ndmin=1)
        entry = {"ours": score_ours(clip, make)}
        if with_aubio:
            entry["aubio"] = score(reference, aubio_file(clip.audio), None)
        for name in peer_names:
            tracked = peer_file(peers, clip, name)
            if tracked is not None:
                entry[name] = score(reference, tracked, None)
        per_clip[clip.name] = entry
    systems = ["ours"] + (["aubio"] if with_aubio else []) + peer_names
    mean = {s: summarise(per_clip, s) for s in systems if any(s in c for c in per_clip.values())}
    return {"clips": per_clip, "mean": mean}


def level_button(results: dict[str, dict], sets: dict[str, list[Clip]], make: Callable[[int], BeatTracker],
                 at_s: float) -> list[dict]:
    """Every clip tracked at twice or half its tempo, again with the button that undoes it pressed
    at `at_s` (an operator who hears it): beat F from 2 s after the press, without and with it."""
    rows = []
    for name, clips in sets.items():
        for clip in clips:
            level = results[name]["clips"][clip.name]["ours"]["level"]
            if level not in ("x2", "x1/2"):
                continue
            reference = np.loadtxt(clip.beats, ndmin=1)
            after = lambda times: mir_eval.beat.trim_beats(times[times >= at_s + 2.0], 0.0)
            plain = track_file(clip.audio, make).beats
            pressed = track_file(clip.audio, make, (at_s, 0.5 if level == "x2" else 2.0)).beats
            rows.append({"set": name, "clip": clip.name, "level": level,
                         "F_without": mir_eval.beat.f_measure(after(reference), after(plain)),
                         "F_with": mir_eval.beat.f_measure(after(reference), after(pressed))})
    return rows


def markdown(results: dict[str, dict]) -> str:
    lines = ["| set | clips | system | F (±70 ms) | CMLt | AMLt | wrong tempo level | lock-on (median) | downbeat F "
             "| meter right |", "|---|---|---|---|---|---|---|---|---|---|"]
    for name, result in results.items():
        for system, m in result["mean"].items():
            label = {"ours": "**choreo online**", "aubio": "aubio `tempo` online",
                     "madmom_online": "madmom 0.16.1 online"}.get(system, f"`{system}`")
            bars = (f"{m['downbeat_F']:.3f} ({m['bar_clips']} clips) | {m['meter_right']} of {m['bar_clips']}"
                    if "downbeat_F" in m else "– | –")
            lines.append(f"| {name} | {m['clips']} | {label} | {m['F']:.3f} | {m['CMLt']:.3f} | {m['AMLt']:.3f} "
                         f"| {m['wrong_level']} of {m['clips']} | {m['lock_s_median']:.1f} s | {bars} |")
    return "\n".join(lines)


def write_wavs(clips: list[Clip], folder: Path) -> None:
    """Each clip as mono 16-bit 44.1 kHz wav (madmom reads nothing else without ffmpeg)."""
    folder.mkdir(parents=True, exist_ok=True)
    for clip in clips:
        audio, rate = sf.read(str(clip.audio), dtype="float64", always_2d=True)
        mono = audio.mean(axis=1)
        if rate != 44100:
            common = math.gcd(44100, rate)
            mono = resample_poly(mono, 44100 // common, rate // common)
        sf.write(str(folder / f"{clip.name}.wav"), np.clip(mono, -1.0, 1.0), 44100, subtype="PCM_16")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=shared_root(),
                        help="shared data root (default ../shared, or $CHOREO_SHARED)")
    parser.add_argument("--sets", default="dev,gtzan,valid,train",
                        help="comma-separated sets: dev, gtzan, valid, train (tang2018 splits); default all")
    parser.add_argument("--json", type=Path, default=Path("runs/beats_eval.json"), help="where to write JSON")
    parser.add_argument("--no-aubio", action="store_true", help="skip the raw aubio baseline")
    parser.add_argument("--peers", type=Path, help="also score <clip>.<tracker>.beats files in this folder")
    parser.add_argument("--wav-out", type=Path, help="write the clips as 16-bit 44.1 kHz wav here, then exit")
    parser.add_argument("--bar-model", type=Path, help="downbeat model JSON (default: the shipped one)")
    parser.add_argument("--tempo-model", type=Path, help="tempo prior JSON (default: the shipped one)")
    parser.add_argument("--onset-model", type=Path, help="beat activation JSON (default: the shipped one)")
    parser.add_argument("--level-button", type=float, metavar="SECONDS",
                        help="also re-track every clip at twice or half its tempo with the x2 / half button "
                             "pressed at SECONDS, and print its beat F from 2 s after, without and with it")
    args = parser.parse_args(argv)
    keys = [k.strip() for k in args.sets.split(",") if k.strip()]
    unknown = [k for k in keys if k not in SET_NAMES]
    if unknown:
        print(f"error: unknown set {unknown[0]!r} (choose from {', '.join(SET_NAMES)})", file=sys.stderr)
        return 2
    models = {}
    for option, key, load, check in ((args.bar_model, "bar_model", load_bar_model, BarTracker),
                                     (args.tempo_model, "tempo_model", load_tempo_model,
                                      functools.partial(TempoEstimator, 100.0)),
                                     (args.onset_model, "onset_model", load_onset_model, OnsetActivation)):
        if option:
            try:
                models[key] = load(option)
                check(model=models[key])  # the right number of weights
            except (OSError, ValueError, KeyError, TypeError) as err:
                print(f"error: cannot read {key.replace('_', ' ')} {option}: {err}", file=sys.stderr)
                return 2
    make: Callable[[int], BeatTracker] = functools.partial(BeatTracker, **models)
    sets = {SET_NAMES[k]: set_clips(args.data, k) for k in keys}
    sets = {k: v for k, v in sets.items() if v}
    if not sets:
        print(f"error: no beat data under {args.data} (set --data or CHOREO_SHARED)", file=sys.stderr)
        return 2
    if args.wav_out:
        for clips in sets.values():
            write_wavs(clips, args.wav_out)
        print(f"wrote {sum(map(len, sets.values()))} wav files to {args.wav_out}")
        return 0
    results = {name: evaluate_set(clips, not args.no_aubio, make, args.peers) for name, clips in sets.items()}
    print(markdown(results))
    if args.level_button is not None:
        rows = level_button(results, sets, make, args.level_button)
        results["level_button"] = {"at_s": args.level_button, "clips": rows}
        for row in rows:
            print(f"{row['set']} {row['clip']} at {row['level']}: beat F from {args.level_button + 2:g} s "
                  f"{row['F_without']:.3f} -> {row['F_with']:.3f} with the button")
        if rows:
            print(f"{len(rows)} clips at x2 or x1/2: mean beat F {np.mean([r['F_without'] for r in rows]):.3f} -> "
                  f"{np.mean([r['F_with'] for r in rows]):.3f}, better on "
                  f"{sum(r['F_with'] > r['F_without'] for r in rows)}")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(results, indent=1))
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
