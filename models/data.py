"""The Tang 2018 ballroom data as training arrays: pose features, mel frames, beat conditioning.

Mel frames come from `realtime.mel.mel_frames`, the live feature code, so training and the show hear
the same features. Beat conditioning (phase to the next beat, beat period, beat frames, the pose at
the next beat) comes from the dataset's beat files here and from the live tracker at run time.
"""

from __future__ import annotations

import csv
import hashlib
import os
import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import soundfile as sf

from realtime.mel import mel_frames
from realtime.pose import Skeleton, encode, load_skeleton, mean_link_lengths

STYLES = ("cha-cha", "rumba", "tango", "waltz")
FPS = 25
BEAT_FEATURES = 4  # sin(2 pi phase), cos(2 pi phase), phase, beat period in seconds
REPO = Path(__file__).resolve().parents[1]


class DataMissing(RuntimeError):
    """The dataset folder is absent or incomplete."""


def default_data_dir() -> Path:
    """../shared/data/tang2018 relative to the repo, or $CHOREO_TANG2018."""
    env = os.environ.get("CHOREO_TANG2018")
    if env:
        return Path(env)
    shared = os.environ.get("CHOREO_SHARED")
    return (Path(shared) if shared else REPO.parent / "shared") / "data" / "tang2018"


def resolve_data_dir(path: str | Path | None) -> Path:
    root = Path(path) if path else default_data_dir()
    if not (root / "manifest.csv").is_file() or not (root / "skeleton.json").is_file():
        raise DataMissing(f"no Tang 2018 dataset at {root} (need manifest.csv and skeleton.json; "
                          f"set --data or CHOREO_TANG2018)")
    return root


def data_hash(root: Path) -> str:
    """sha256 of manifest.csv + skeleton.json; the manifest lists every audio and motion sha256."""
    digest = hashlib.sha256()
    for name in ("manifest.csv", "skeleton.json"):
        digest.update((root / name).read_bytes())
    return digest.hexdigest()


def read_manifest(root: Path) -> list[dict]:
    with open(root / "manifest.csv", newline="") as handle:
        return list(csv.DictReader(handle))


def style_vector(style: str) -> np.ndarray:
    vector = np.zeros(len(STYLES), np.float32)
    vector[STYLES.index(style)] = 1.0
    return vector


def beat_conditioning(beats: np.ndarray, frames: int, fps: int = FPS):
    """Per-frame beat features [T, 4], beat-fire flags [T] and next-beat frame index [T].

    Phase runs 0 -> 1 from one beat to the next; outside the annotated beats the first/last
    interval is extrapolated, as a tracker would coast.
    """
    beats = np.asarray(beats, dtype=np.float64).reshape(-1)
    if beats.size < 2:
        raise ValueError("need at least two beats")
    period0, period1 = beats[1] - beats[0], beats[-1] - beats[-2]
    before = beats[0] - period0 * np.arange(int(beats[0] / period0) + 2, 0, -1)
    after = beats[-1] + period1 * np.arange(1, int((frames / fps - beats[-1]) / period1) + 3)
    grid = np.concatenate([before, beats, after])
    times = np.arange(frames) / fps
    k = np.clip(np.searchsorted(grid, times, side="right") - 1, 0, grid.size - 2)
    period = grid[k + 1] - grid[k]
    phase = np.clip((times - grid[k]) / period, 0.0, 1.0)
    features = np.stack([np.sin(2 * np.pi * phase), np.cos(2 * np.pi * phase), phase, period], -1)
    beat_frames = np.round(beats * fps).astype(int)
    fired = np.zeros(frames, np.float32)
    fired[beat_frames[(beat_frames >= 0) & (beat_frames < frames)]] = 1.0
    next_frame = np.clip(np.round(grid[k + 1] * fps).astype(int), 0, frames - 1)
    return features.astype(np.float32), fired, next_frame


@dataclass
class Dance:
    """One dance, aligned frame by frame."""

    id: str
    style: str
    positions: np.ndarray   # [T, 21, 3] metres
    features: np.ndarray    # [T, 64] pose features
    mel: np.ndarray         # [T, 80]
    beat: np.ndarray        # [T, 4] beat features
    fired: np.ndarray       # [T] 1 on beat frames
    next_beat: np.ndarray   # [T] frame index of the next beat
    beats: np.ndarray       # beat times (s)

    @property
    def frames(self) -> int:
        return self.features.shape[0]


def load_audio(path: Path) -> tuple[np.ndarray, int]:
    signal, rate = sf.read(str(path), dtype="float32", always_2d=True)
    return signal.mean(axis=1), rate


def load_dances(root: Path, split: str | tuple[str, ...], skeleton: Skeleton | None = None,
                ids: list[str] | None = None, max_seconds: float | None = None) -> list[Dance]:
    """Load the dances of one split (or the given ids), optionally cut to their first seconds."""
    splits = (split,) if isinstance(split, str) else split
    skeleton = skeleton or load_skeleton(root / "skeleton.json")
    dances = []
    for row in read_manifest(root):
        if (ids is not None and row["id"] not in ids) or (ids is None and row["split"] not in splits):
            continue
        positions = np.load(root / "motion" / f"{row['id']}.npy").astype(np.float32)
        signal, rate = load_audio(root / "audio" / f"{row['id']}.ogg")
        mel = mel_frames(signal, rate, FPS)
        frames = min(len(positions), len(mel))
        if max_seconds is not None:
            frames = min(frames, int(max_seconds * FPS))
        positions, mel = positions[:frames], mel[:frames]
        beats = np.loadtxt(root / "beats" / f"{row['id']}.txt", ndmin=1)
        beat, fired, next_beat = beat_conditioning(beats, frames)
        dances.append(Dance(row["id"], row["style"], positions, encode(positions, skeleton), mel,
                            beat, fired, next_beat, beats[beats < frames / FPS]))
    if not dances:
        raise DataMissing(f"no dances for split {splits} / ids {ids} in {root}")
    return dances


def fit_skeleton(root: Path, dances: list[Dance]) -> Skeleton:
    """The dataset skeleton with link lengths fixed to the mean over the given (training) dances."""
    skeleton = load_skeleton(root / "skeleton.json")
    return skeleton.with_lengths(mean_link_lengths([d.positions for d in dances], skeleton))


def normalisation(dances: list[Dance]):
    """Pose and mel mean/std over the given (training) dances: the models' input scaling."""
    feats = np.concatenate([d.features for d in dances])
    mels = np.concatenate([d.mel for d in dances])
    std = feats.std(0) + 1e-3
    return feats.mean(0), std, mels.mean(0), mels.std(0) + 1e-3


def git_revision() -> str:
    """HEAD, with -dirty when models/ or realtime/ have uncommitted changes (for provenance)."""
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True,
                             check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "models", "realtime"], cwd=REPO,
                               capture_output=True, text=True).stdout.strip()
        return rev + ("-dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
