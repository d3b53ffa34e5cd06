"""Build the motion database from the train split: `python -m models.build_motion_db [--out PATH]`.

Deterministic (same data, same code -> the same arrays). Valid and test dances are never read, so the
evaluation against valid real dances stays fair. See realtime/dance/motion_db.py for what is stored.
"""

from __future__ import annotations

import argparse
import shlex
import sys
import time
from pathlib import Path

import numpy as np

from models.data import (FPS, STYLES, DataMissing, data_hash, fit_skeleton, git_revision, load_dances,
                         normalisation, read_manifest, resolve_data_dir)
from models.metrics import motion_beats
from realtime.dance.motion_db import (DEFAULT_DATABASE, FEATURE_DIMS, MATCH_FEATURES, POSE_DIMS,
                                      MotionDatabase, MusicSummary, beat_hits, body_joints, copy_groups,
                                      foot_contacts, future_trajectory, grounded, match_vector)
from realtime.pose import decode, heading


# Captured feet already hold the floor: the pin only catches what warping and switching loosen,
# lower and slower than for generated motion (the generative default held every slow foot and
# snapped it free, doubling the peak acceleration of captured motion: 68 against 52 m/s^2).
MATCHED_FOOT_PIN = {"contact_height": 0.08, "pin_speed": 0.005, "max_stretch": 0.08, "release_decay": 0.8}

SNAP_FRACTION = 0.2  # a dataset beat moves to the dance's nearest speed minimum within 0.2 of a beat


def snapped_beats(beat_frames: np.ndarray, speed_minima: np.ndarray,
                  fraction: float = SNAP_FRACTION) -> np.ndarray:
    """Each beat (frames) moved to the dance's nearest speed minimum, where one lies within
    `fraction` of the dance's beat period (else left where the annotation has it).

    A clip runs from a beat to the next, so clips then begin and end where the dancer's motion
    is slowest: the matcher switches at a clip's end, and a switch there joins two near-standstills
    (the transition points of a motion graph). The minima are the capture's own (what the dancer
    did; `beat_hit` reads those of the database's playback). Measured in docs/motion-matching.md
    ("Clips from speed minimum to speed minimum")."""
    if not len(speed_minima) or len(beat_frames) < 2:
        return beat_frames
    reach = fraction * float(np.median(np.diff(beat_frames)))
    nearest = speed_minima[np.abs(beat_frames[:, None] - speed_minima[None, :]).argmin(1)].astype(np.float64)
    return np.where(np.abs(nearest - beat_frames) <= reach, nearest, beat_frames)


def bar_positions(beats: np.ndarray, downbeats_file: Path, meter: int) -> np.ndarray:
    """1..meter for each beat from the dataset's bar starts; 0 where the dance has none."""
    if not downbeats_file.is_file():
        return np.zeros(len(beats), np.int8)
    downbeats = np.loadtxt(downbeats_file, ndmin=1)
    first = int(np.argmin(np.abs(beats - downbeats[0])))  # the bar grid is regular in beats
    return ((np.arange(len(beats)) - first) % meter + 1).astype(np.int8)


def build(root: Path, ids: list[str] | None = None, snap_fraction: float = SNAP_FRACTION) -> MotionDatabase:
    """The database of the train split (or of the given train dances)."""
    train = load_dances(root, "train")
    if ids is not None:
        train = [d for d in train if d.id in ids]
    skeleton = fit_skeleton(root, train)
    pose_mean, pose_std, _, _ = normalisation(train)
    features, contacts, trajectory, dance_of_frame = [], [], [], []
    beats: dict[str, list] = {k: [] for k in ("frame", "dance", "style", "period", "match", "music",
                                               "speed", "pose", "next_pose", "has_next", "bar", "hit")}
    meters = {row["id"]: int(row["beats_per_bar"]) for row in read_manifest(root)}
    offset = 0
    for index, dance in enumerate(train):
        frames = dance.frames
        dance.features = grounded(dance.features, dance.positions, skeleton)
        features.append(dance.features)
        contacts.append(foot_contacts(dance.positions))
        trajectory.append(future_trajectory(dance.positions.astype(np.float64),
                                            heading(dance.positions.astype(np.float64), skeleton)))
        dance_of_frame.append(np.full(frames, index))
        summary = MusicSummary(dance.mel.shape[1])
        music = np.stack([summary.process(frame) for frame in dance.mel])
        body = body_joints(dance.features, skeleton)
        limb = np.zeros(frames)
        limb[1:] = np.linalg.norm(body[1:, 1:] - body[:-1, 1:], axis=-1).mean(-1) * FPS
        minima = motion_beats(decode(dance.features, skeleton), FPS)  # as the database plays it
        snapped = snapped_beats(dance.beats * FPS, motion_beats(dance.positions, FPS), snap_fraction)
        kept = (snapped >= 1) & (snapped <= frames - 2)
        positions = snapped[kept]
        bars = bar_positions(dance.beats, root / "downbeats" / f"{dance.id}.txt", meters[dance.id])[kept]
        beats["hit"].extend(beat_hits(positions, minima))
        for k, position in enumerate(positions):
            at = int(round(position))
            nxt = positions[k + 1] if k + 1 < len(positions) else None
            beats["frame"].append(offset + position)
            beats["dance"].append(index)
            beats["style"].append(STYLES.index(dance.style))
            beats["period"].append(((nxt - position) if nxt is not None else
                                    (position - positions[k - 1])) / FPS)
            beats["match"].append(match_vector(dance.features[at], dance.features[at - 1], skeleton))
            beats["music"].append(music[at])
            end = int(round(nxt)) if nxt is not None else at + 1
            beats["speed"].append(limb[at:end + 1].mean())
            beats["pose"].append(dance.features[at])
            beats["next_pose"].append(dance.features[int(round(nxt)) if nxt is not None else at])
            beats["has_next"].append(nxt is not None)
            beats["bar"].append(bars[k])
        offset += frames
    style = np.asarray(beats["style"])
    speed = np.asarray(beats["speed"])
    energy = np.zeros_like(speed)
    for s in np.unique(style):  # liveliness relative to the style's own clips
        energy[style == s] = (speed[style == s] - speed[style == s].mean()) / speed[style == s].std()
    match = np.asarray(beats["match"], np.float32)
    scale, start = np.zeros(match.shape[1], np.float32), 0
    for name in MATCH_FEATURES:  # each group scaled by its mean spread, orangeduck-style
        width = FEATURE_DIMS[name]
        scale[start:start + width] = match[:, start:start + width].std(0).mean() + 1e-6
        start += width
    music = np.asarray(beats["music"], np.float32)
    normalised = lambda poses: ((np.asarray(poses, np.float32) - pose_mean) / pose_std)[:, :POSE_DIMS]
    copies = copy_groups(normalised(beats["pose"]), normalised(beats["next_pose"]), style)
    meta = {"styles": list(STYLES), "fps": FPS, "dance_ids": [d.id for d in train],
            "dance_styles": [d.style for d in train],
            "frames": int(offset), "beats": int(len(style)), "motions": int(len(np.unique(copies))),
            "meters": {name: 3 if name == "waltz" else 4 for name in STYLES},
            "link_lengths": [float(x) for x in skeleton.lengths],
            "match_features": {name: FEATURE_DIMS[name] for name in MATCH_FEATURES},
            "music_summary": {"groups": MusicSummary.GROUPS, "frames": MusicSummary.FRAMES},
            "foot_pin": MATCHED_FOOT_PIN,
            "data_hash": data_hash(root), "git_revision": git_revision(),
            "build_command": "python -m models.build_motion_db " + " ".join(
                shlex.quote(a) for a in sys.argv[1:])}
    return MotionDatabase(
        meta=meta, features=np.concatenate(features).astype(np.float32),
        contacts=np.concatenate(contacts), trajectory=np.concatenate(trajectory).astype(np.float32),
        dance_of_frame=np.concatenate(dance_of_frame).astype(np.int16),
        beat_frame=np.asarray(beats["frame"], np.float64), beat_dance=np.asarray(beats["dance"], np.int16),
        beat_style=style.astype(np.int8), beat_period=np.asarray(beats["period"], np.float32),
        beat_match=match, beat_music=music, beat_energy=energy.astype(np.float32),
        beat_hit=np.asarray(beats["hit"], np.float32),
        beat_next_pose=np.asarray(beats["next_pose"], np.float32),
        has_next=np.asarray(beats["has_next"], bool), beat_bar=np.asarray(beats["bar"], np.int8),
        beat_copy=copies,
        pose_mean=pose_mean.astype(np.float32), pose_std=pose_std.astype(np.float32),
        match_scale=scale, music_mean=music.mean(0), music_std=music.std(0) + 1e-3)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", default=None, help="the tang2018 folder (default ../shared/data/tang2018)")
    p.add_argument("--out", default=str(DEFAULT_DATABASE))
    p.add_argument("--snap-fraction", type=float, default=SNAP_FRACTION,
                   help=f"move each beat to the capture's nearest speed minimum within this fraction of "
                        f"a beat (0 = the annotated beats; default {SNAP_FRACTION})")
    args = p.parse_args(argv)
    if not 0.0 <= args.snap_fraction < 0.5:
        p.error("--snap-fraction must be in [0, 0.5)")
    began = time.time()
    try:
        db = build(resolve_data_dir(args.data), snap_fraction=args.snap_fraction)
    except (DataMissing, OSError, ValueError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    out = Path(args.out)
    db.meta["build_seconds"] = round(time.time() - began, 1)
    db.save(out)
    print(f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB): {db.meta['frames']} frames, "
          f"{db.meta['beats']} beats ({db.meta['motions']} distinct motions) from {len(db.dance_ids)} train dances in {db.meta['build_seconds']} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
