"""Train the style recogniser: `python -m models.train_style [--data DIR --out models/style.npz]`.

Every train and valid song of the Tang 2018 set is streamed through the live analysis
(`realtime.style.stream.analysed_frames` -> `StyleFeatures`, the show's own code), giving the
feature vectors the classifier would see at each decision, from the first seconds on. Two linear
discriminant analyses are fitted on the **train** songs only (each song weighs the same within its
style, each style the same): one on songs' openings, scoring until `switch_s` of a song is heard,
and one on whole songs, scoring after. They are checked by a leave-one-song-out cross-validation
on train (every train song classified by models that never heard it, run through the live glide
frame by frame) and on the 5 valid songs; both results go into the model's metadata
(`models/style.json`).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from models.data import STYLES, DataMissing, data_hash, read_manifest, resolve_data_dir
from realtime.audio import FileSource
from realtime.mel import MelConfig
from realtime.style.features import StyleFeatures
from realtime.style.recogniser import DEFAULT_STYLE_MODEL, StyleGlide, StyleModel
from realtime.style.stream import analysed_frames

FPS = 25
CHECK_AT_S = 15.0
FIT_SECONDS = 30.0  # the early model: the decision is made in a song's first seconds, fit on what is heard then
SWITCH_GRID_S = (15.0, 20.0, 30.0)  # when the whole-song model takes over, picked by the cross-validation
SHRINKAGE_GRID = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)
# Dances of the Tang 2018 set danced to one song (its README, "Splits"): a cross-validation that
# left out one while training on the other would test on a song it trained on.
SHARED_SONGS = (("T_1", "T_9"),)


@dataclass
class Song:
    """One song's decisions: the frames at which features were due, the music heard then and the vectors."""

    id: str
    style: str
    frames: int
    due: np.ndarray      # [n] frame index of each feature vector
    heard: np.ndarray    # [n] seconds of music summarised then (silent frames apart: what the live stage counts)
    vectors: np.ndarray  # [n, F]


def song_features(path: Path, song_id: str, style: str) -> Song:
    due, heard, vectors, frames = [], [], [], 0
    with FileSource(path, block_size=FileSource.FAST_BLOCK, realtime=False) as source:
        features = StyleFeatures(MelConfig(source.sample_rate, FPS))  # the beats' sample clock
        for frames, (mel, state) in enumerate(analysed_frames(source, FPS), start=1):
            vector = features.process(mel, state)
            if vector is not None:
                due.append(frames - 1)
                heard.append(features.frames / FPS)
                vectors.append(vector)
    return Song(song_id, style, frames, np.asarray(due, int), np.asarray(heard),
                np.asarray(vectors).reshape(len(due), features.size))


def sample_weights(songs: list[Song]) -> np.ndarray:
    """Each style weighs the same, and each song the same within its style."""
    per_style = {s: sum(song.style == s for song in songs) for s in STYLES}
    return np.concatenate([np.full(len(song.due), 1.0 / (per_style[song.style] * len(song.due) * len(STYLES)))
                           for song in songs])


def fit(songs: list[Song], shrinkage: float, switch_s: float) -> StyleModel:
    """The two stages: until `switch_s` of a song is heard, an LDA fitted on each song's first
    FIT_SECONDS (what the early decision hears); after, one fitted on whole songs (the features
    then summarise the last 15 s, wherever in the song: a long song's later parts count too)."""
    stages = [lda(songs, shrinkage, FIT_SECONDS), lda(songs, shrinkage, math.inf)]
    return StyleModel(STYLES, np.array([switch_s, math.inf]), *(np.stack(part) for part in zip(*stages)))


def lda(songs: list[Song], shrinkage: float, within_s: float,
        stride: int = 5) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Linear discriminant analysis on standardised features: one mean per style, one pooled
    within-style covariance shrunk towards a multiple of the identity (`shrinkage` 0 ... 1), equal
    priors; fitted on every `stride`-th vector (one a second) of each song's first `within_s`
    heard, each weighted as `sample_weights`. Its class scores are linear, so the live model is the
    same product as a softmax regression's; with 49 songs it estimates fewer free numbers (the
    covariance is shared and shrunk) and scored higher in the cross-validation (docs/style.md).
    Returns (mean, scale, weights, bias) for `StyleModel`."""
    thinned = []
    for s in songs:
        keep = s.heard < within_s
        thinned.append(Song(s.id, s.style, s.frames, s.due[keep][::stride], s.heard[keep][::stride],
                            s.vectors[keep][::stride]))
    x = np.concatenate([song.vectors for song in thinned])
    y = np.concatenate([np.full(len(song.due), STYLES.index(song.style)) for song in thinned])
    w = sample_weights(thinned)
    w = w / w.sum()
    mean = w @ x
    scale = np.sqrt(w @ (x - mean) ** 2) + 1e-6
    z = (x - mean) / scale
    centres = np.stack([w[y == k] @ z[y == k] / w[y == k].sum() for k in range(len(STYLES))])
    within = z - centres[y]
    covariance = (within * w[:, None]).T @ within
    covariance = ((1.0 - shrinkage) * covariance
                  + shrinkage * np.trace(covariance) / len(covariance) * np.eye(len(covariance)))
    weights = np.linalg.solve(covariance, centres.T)  # [F, styles]
    bias = -0.5 * np.sum(centres.T * weights, axis=0)
    return mean, scale, weights, bias


def replay(model: StyleModel, song: Song, every: int) -> dict:
    """The song through the live decision (model + StyleGlide, a vector every `every` frames),
    frame by frame: what the show picks."""
    glide = StyleGlide(len(STYLES), FPS, every)
    probabilities = (dict(zip(song.due.tolist(), model.predict(song.vectors, song.heard)))
                     if len(song.due) else {})
    truth = STYLES.index(song.style)
    check = min(int(CHECK_AT_S * FPS), song.frames - 1)
    decided_at = first_choice = None
    dominant = []
    for k in range(song.frames):
        weights = glide.process(probabilities.get(k))
        if decided_at is None and glide.choice is not None:
            decided_at, first_choice = k / FPS, glide.choice
        dominant.append(int(weights.argmax()) if weights.max() >= 0.5 else -1)  # -1: still a blend
    dominant = np.asarray(dominant)
    wrong = np.flatnonzero(dominant != truth)
    right_from = 0.0 if not wrong.size else None if wrong[-1] == song.frames - 1 else float(wrong[-1] + 1) / FPS
    return {"id": song.id, "style": song.style, "at_15s": STYLES[dominant[check]] if dominant[check] >= 0 else "blend",
            "right_at_15s": bool(dominant[check] == truth),
            "right_from_15s": bool(np.all(dominant[check:] == truth)),
            "right_from_s": right_from,  # right from then to the song's end (None: wrong at the end)
            "decided_s": decided_at, "first_choice_right": first_choice == truth,
            "right_after_15s": round(float(np.mean(dominant[check:] == truth)), 3)}


def summarise(rows: list[dict]) -> dict:
    decided = [r["decided_s"] for r in rows if r["decided_s"] is not None]
    return {"songs": len(rows), "right_at_15s": sum(r["right_at_15s"] for r in rows),
            "right_from_15s": sum(r["right_from_15s"] for r in rows),
            "accuracy_at_15s": round(sum(r["right_at_15s"] for r in rows) / len(rows), 3),
            "first_choice_right": sum(r["first_choice_right"] for r in rows),
            "decided_s_median": round(float(np.median(decided)), 2) if decided else None,
            "decided_s_max": round(float(np.max(decided)), 2) if decided else None,
            "undecided": len(rows) - len(decided),
            "time_right_after_15s": round(float(np.mean([r["right_after_15s"] for r in rows])), 3)}


def same_song(song_id: str) -> set[str]:
    """The ids of the dances to this dance's song, itself included."""
    return next((set(group) for group in SHARED_SONGS if song_id in group), {song_id})


def cross_validate(songs: list[Song], shrinkage: float, switch_s: float, every: int) -> list[dict]:
    """Leave one song out: each dance is judged by a model fitted on the dances to other songs."""
    return [replay(fit([other for other in songs if other.id not in same_song(song.id)], shrinkage, switch_s),
                   song, every) for song in songs]


def ranking(summary: dict) -> tuple:
    """What the grid picks by: songs right from 15 s to their end, then right 15 s in, then the time right after."""
    return summary["right_from_15s"], summary["right_at_15s"], summary["time_right_after_15s"]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", default=None, help="Tang 2018 folder (default ../shared/data/tang2018 or $CHOREO_TANG2018)")
    p.add_argument("--out", type=Path, default=DEFAULT_STYLE_MODEL, help="weights .npz (its .json beside it)")
    p.add_argument("--shrinkage", type=float, default=None,
                   help="covariance shrinkage 0-1 (default: the best of a grid by the cross-validation)")
    p.add_argument("--switch", type=float, default=None, metavar="SECONDS",
                   help="when the whole-song model takes over (default: the best of a grid by the cross-validation)")
    p.add_argument("--features-cache", type=Path, default=None,
                   help="keep the streamed features in this .npz (reused while the feature code is unchanged)")
    args = p.parse_args(argv)
    try:
        root = resolve_data_dir(args.data)
    except DataMissing as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    started = time.monotonic()
    config = MelConfig(22050, FPS)
    description = StyleFeatures(config).describe()
    rows = [r for r in read_manifest(root) if r["split"] in ("train", "valid")]
    songs = load_cache(args.features_cache, description) if args.features_cache else None
    if songs is None:
        songs = {}
        for row in rows:
            songs[row["id"]] = song_features(root / "audio" / f"{row['id']}.ogg", row["id"], row["style"])
            print(f"  {row['id']}: {songs[row['id']].frames} frames", file=sys.stderr)
        if args.features_cache:
            save_cache(args.features_cache, description, songs)
    train = [songs[r["id"]] for r in rows if r["split"] == "train"]
    valid = [songs[r["id"]] for r in rows if r["split"] == "valid"]
    grid = [(shrinkage, switch) for shrinkage in ([args.shrinkage] if args.shrinkage is not None else SHRINKAGE_GRID)
            for switch in ([args.switch] if args.switch is not None else SWITCH_GRID_S)]
    cv = {}
    for shrinkage, switch in grid:
        per_song = cross_validate(train, shrinkage, switch, description["every_frames"])
        cv[shrinkage, switch] = summarise(per_song), per_song
        print(f"shrinkage {shrinkage:g}, switch {switch:g} s: cross-validation {cv[shrinkage, switch][0]}",
              file=sys.stderr)
    best = max(grid, key=lambda k: ranking(cv[k][0]))
    model = fit(train, *best)
    valid_rows = [replay(model, song, description["every_frames"]) for song in valid]
    meta = {"mel": config.describe(), "features": description,
            "classifier": "linear discriminant analysis (pooled covariance shrunk towards the identity), "
                          "an early and a whole-song stage",
            "shrinkage": best[0], "switch_s": best[1], "fit_seconds_early": FIT_SECONDS,
            "cross_validation_grid": {f"{k:g} {w:g}": cv[k, w][0] for k, w in grid}, "data_sha256": data_hash(root),
            "train_ids": [s.id for s in train], "valid_ids": [s.id for s in valid],
            # what decides the model (the data is its sha256 above; where files lie and a cache do not)
            "command": " ".join(["python -m models.train_style"]
                                + [f"--{name} {value:g}" for name, value in (("shrinkage", args.shrinkage),
                                                                              ("switch", args.switch))
                                   if value is not None]),
            "cross_validation": {"kind": "leave one train song out (T_1 and T_9 share one)", **cv[best][0],
                                 "per_song": cv[best][1]},
            "valid": {**summarise(valid_rows), "per_song": valid_rows},
            "train_seconds": round(time.monotonic() - started, 1)}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    model.save(args.out, meta)
    print(f"wrote {args.out} (+ .json): shrinkage {best[0]:g}, switch {best[1]:g} s; cross-validation {cv[best][0]}; "
          f"valid {summarise(valid_rows)}")
    for row in valid_rows:
        print(f"  valid {row}")
    return 0


def save_cache(path: Path, description: dict, songs: dict[str, Song]) -> None:
    arrays = {"description": np.array(repr(description))}
    for song in songs.values():
        arrays[f"{song.id}|{song.style}|{song.frames}|due"] = song.due
        arrays[f"{song.id}|{song.style}|{song.frames}|heard"] = song.heard
        arrays[f"{song.id}|{song.style}|{song.frames}|vectors"] = song.vectors
    np.savez(path, **arrays)


def load_cache(path: Path, description: dict) -> dict[str, Song] | None:
    """The cached songs, or None if absent or made by other feature parameters."""
    if not path.is_file():
        return None
    with np.load(path, allow_pickle=False) as arrays:
        if str(arrays["description"]) != repr(description):
            return None
        songs = {}
        for key in arrays.files:
            if key.endswith("|due"):
                song_id, style, frames, _ = key.split("|")
                base = key[:-len("due")]
                songs[song_id] = Song(song_id, style, int(frames), arrays[key], arrays[base + "heard"],
                                      arrays[base + "vectors"])
        return songs


if __name__ == "__main__":
    sys.exit(main())
