"""The motion database: captured dance as plain arrays, and the feature code that indexes it.

Built from the train split by `python -m models.build_motion_db` (valid stays unseen) and loaded by
the runtime with numpy only. Per frame: the pose features of realtime.pose (heading-aligned link
unit vectors, pelvis height, root velocity and turn: what playback feeds forward kinematics), foot
contacts and the root's future trajectory. Per beat of the dataset's beat files (a clip runs from
one beat to the next): where it lies, its dance and style, its tempo, its matching features, the
music heard up to it, its liveliness, how squarely the dance it starts stops on the beat, the
pose at the next beat (what the planner proposes) and which captured motion it is (the dances reuse
stretches of capture: clips that are one motion share a number, so variety counts motions, not files).

The functions here are the one definition of every matching feature, used by the builder on the
data and by the matcher on the live pose, in the spirit of orangeduck's Motion-Matching: each
feature is one small function, and each has its own visible weight in `FEATURE_WEIGHTS`.
"""

from __future__ import annotations

import hashlib
import json
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from realtime.pose import FEATURES, HEIGHT, TURN, VELOCITY, Skeleton, body_positions

FORMAT = "choreo-motion-db-v2"
DEFAULT_DATABASE = Path(__file__).resolve().parents[2] / "models" / "motion_db.npz"

# joints of the matching features (skeleton.json order)
FEET = (13, 18)            # L_ankle, R_ankle
TOES = (15, 20)            # L_toe, R_toe
HANDS = (6, 10)            # L_hand, R_hand
TRAJECTORY_FRAMES = (10, 20, 30)  # the root's future, 0.4 / 0.8 / 1.2 s ahead at 25 fps
CONTACT_HEIGHT = 0.10      # a foot is on the floor when its toe is this low (m) ...
CONTACT_SPEED = 0.02       # ... and moves less than this per frame (m)
HIT_SIGMA = 1.5            # frames: how near a beat the motion's speed minimum must fall to hit it
HIT_BEATS = 8              # a clip's hit is that of the stretch it starts (its continuations play on)
POSE_DIMS = FEATURES - 3   # link directions + height: the pose, without the root's motion
COPY_TOLERANCE = 0.1       # clips whose start and end poses lie this close (mean |z|) are one motion


class MotionDatabaseError(RuntimeError):
    """The motion database is missing, corrupt, or does not match the runtime."""


def body_joints(features: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    """Joint offsets from the pelvis in the body heading frame, [..., 21, 3] (pelvis height added)."""
    lengths = np.asarray(skeleton.lengths, np.float64)
    joints = body_positions(np.asarray(features, np.float64), lengths,
                            skeleton.ancestry().astype(np.float64))
    joints[..., 1] += np.asarray(features, np.float64)[..., HEIGHT, None]
    return joints


FOOT_JOINTS = (13, 14, 15, 18, 19, 20)  # ankles, heels, toes


def grounded(features: np.ndarray, positions: np.ndarray, skeleton: Skeleton,
             smoothing_frames: float = 10.0) -> np.ndarray:
    """Features whose pelvis height puts the lowest foot joint where the capture had it.

    The fixed skeleton has the training set's mean link lengths; a dancer with longer legs,
    replayed on it from the captured pelvis height, floats (cha-cha and rumba by ~9 cm: both feet
    15 cm up in a fifth of the frames). The height shift that fixes it is smoothed (a Gaussian of
    `smoothing_frames`): shifted frame by frame, the body jitters whenever the lowest joint passes
    from one foot to the other (in a throwaway check, the train dances so replayed scored FID_k 38
    against valid instead of 22)."""
    out = np.array(features, np.float32)
    fk_low = body_joints(out, skeleton)[:, FOOT_JOINTS, 1].min(1)
    shift = positions[:, FOOT_JOINTS, 1].min(1) - fk_low
    radius = int(3 * smoothing_frames)
    kernel = np.exp(-0.5 * (np.arange(-radius, radius + 1) / smoothing_frames) ** 2)
    padded = np.pad(shift, radius, mode="edge")
    out[:, HEIGHT] += np.convolve(padded, kernel / kernel.sum(), mode="valid")
    return out


# -- matching features: one small function each ----------------------------------------------------
def feet_position(body: np.ndarray) -> np.ndarray:
    return body[..., FEET, :].reshape(body.shape[:-2] + (6,))


def feet_velocity(body: np.ndarray, body_before: np.ndarray) -> np.ndarray:
    return feet_position(body) - feet_position(body_before)


def hands_position(body: np.ndarray) -> np.ndarray:
    return body[..., HANDS, :].reshape(body.shape[:-2] + (6,))


def hands_velocity(body: np.ndarray, body_before: np.ndarray) -> np.ndarray:
    return hands_position(body) - hands_position(body_before)


def root_motion(features: np.ndarray) -> np.ndarray:
    """Pelvis height, horizontal velocity (m/frame, body frame) and turn (rad/frame)."""
    return np.concatenate([features[..., HEIGHT:HEIGHT + 1], features[..., VELOCITY],
                           features[..., TURN:TURN + 1]], -1)


MATCH_FEATURES = ("feet_position", "feet_velocity", "hands_position", "hands_velocity", "root_motion")
FEATURE_DIMS = {"feet_position": 6, "feet_velocity": 6, "hands_position": 6, "hands_velocity": 6,
                "root_motion": 4}
# The continuity cost's weights (each group is first scaled to unit spread over the database).
FEATURE_WEIGHTS = {"feet_position": 1.0, "feet_velocity": 1.0, "hands_position": 0.75,
                   "hands_velocity": 0.75, "root_motion": 0.5}


def match_vector(features: np.ndarray, features_before: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    """The raw (unscaled) matching vector of a pose and the pose one frame before, [..., 28]."""
    body, before = body_joints(features, skeleton), body_joints(features_before, skeleton)
    return np.concatenate([feet_position(body), feet_velocity(body, before), hands_position(body),
                           hands_velocity(body, before), root_motion(np.asarray(features))], -1)


def foot_contacts(positions: np.ndarray) -> np.ndarray:
    """[T, 2] bool: left/right toe low and slow (world positions, m)."""
    toes = positions[:, TOES, :]
    speed = np.zeros(toes.shape[:2])
    speed[1:] = np.linalg.norm(toes[1:] - toes[:-1], axis=-1)
    return (toes[..., 1] < CONTACT_HEIGHT) & (speed < CONTACT_SPEED)


def future_trajectory(positions: np.ndarray, headings: np.ndarray) -> np.ndarray:
    """[T, 6]: the pelvis on the floor 10/20/30 frames ahead, in this frame's heading frame (x, z)."""
    frames = len(positions)
    out = np.zeros((frames, 2 * len(TRAJECTORY_FRAMES)))
    c, s = np.cos(headings), np.sin(headings)
    for i, ahead in enumerate(TRAJECTORY_FRAMES):
        later = positions[np.minimum(np.arange(frames) + ahead, frames - 1), 0]
        d = later - positions[:, 0]
        out[:, 2 * i] = c * d[:, 0] - s * d[:, 2]       # rotation_y(-theta) @ d
        out[:, 2 * i + 1] = s * d[:, 0] + c * d[:, 2]
    return out


def beat_hits(beat_frames: np.ndarray, speed_minima: np.ndarray) -> np.ndarray:
    """Per beat of one dance (frames), how squarely its captured motion stops on the beats: the
    mean over the beat and the next HIT_BEATS - 1 of exp(-d^2 / 2 HIT_SIGMA^2), d = the frames from a
    beat to the nearest local minimum of joint speed (`speed_minima`, models.metrics.motion_beats:
    what BAS reads). Dancers hit the beat by slowing into it; much of the captured dance does not."""
    if not len(speed_minima):
        return np.zeros(len(beat_frames), np.float32)
    distance = np.abs(np.asarray(beat_frames, np.float64)[:, None] - speed_minima[None]).min(1)
    total = np.r_[0.0, np.cumsum(np.exp(-distance ** 2 / (2.0 * HIT_SIGMA ** 2)))]
    start = np.arange(len(beat_frames))
    end = np.minimum(start + HIT_BEATS, len(beat_frames))
    return ((total[end] - total[start]) / (end - start)).astype(np.float32)


class MusicSummary:
    """What the music has sounded like lately, per video frame: the log-mel level of 8 band groups
    and its rise (onset activity) per group, each smoothed over about 2 s. Causal; the builder runs
    it over each training song and the runtime over the live mel frames: one definition."""

    GROUPS = 8
    FRAMES = 50  # smoothing time constant, frames (2 s at 25 fps)

    def __init__(self, n_mels: int = 80) -> None:
        self._edges = np.linspace(0, n_mels, self.GROUPS + 1).astype(int)
        self.reset()

    def reset(self) -> None:
        self._level: np.ndarray | None = None
        self._flux = np.zeros(self.GROUPS)
        self._previous: np.ndarray | None = None

    def process(self, mel_frame: np.ndarray) -> np.ndarray:
        bands = np.add.reduceat(np.asarray(mel_frame, np.float64), self._edges[:-1]) / \
            np.diff(self._edges)
        if not np.isfinite(bands).all():  # a bad frame is not heard: the summary would stay NaN
            bands = self._previous if self._previous is not None else np.zeros(self.GROUPS)
        alpha = 1.0 / self.FRAMES
        if self._level is None:
            self._level = bands.copy()
        self._level += alpha * (bands - self._level)
        rise = np.maximum(bands - self._previous, 0.0) if self._previous is not None else \
            np.zeros(self.GROUPS)
        self._flux += alpha * (rise - self._flux)
        self._previous = bands
        return np.concatenate([self._level, self._flux])


def copy_groups(start: np.ndarray, end: np.ndarray, style: np.ndarray,
                tolerance: float = COPY_TOLERANCE) -> np.ndarray:
    """Per clip, the number of the captured motion it is: clips of one style whose start and end
    poses ([B, POSE_DIMS], normalised) both lie within `tolerance` (mean |z|) are one motion, and
    so is a chain of them; numbered by the motion's first clip. The Tang 2018 dances reuse
    stretches of capture (runs of 100-300 identical frames across dances, its README says): a
    variety rule that counts clips would let one motion come back from another file every few
    seconds (docs/motion-matching.md, "Variety")."""
    parent = np.arange(len(start))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for s in np.unique(style):
        members = np.flatnonzero(style == s)
        for first in range(0, len(members), 256):  # blocks of 256 rows: a few tens of MB at a time
            block = members[first:first + 256]
            near = (np.abs(start[block, None] - start[None, members]).mean(-1) < tolerance) & \
                (np.abs(end[block, None] - end[None, members]).mean(-1) < tolerance)
            for i, j in zip(*np.nonzero(near)):
                a, b = root(int(block[i])), root(int(members[j]))
                if a != b:
                    parent[max(a, b)] = min(a, b)
    return np.array([root(i) for i in range(len(start))], np.int32)


@dataclass
class MotionDatabase:
    """The arrays of one database (see the module doc); `load` checks it against its metadata."""

    meta: dict
    features: np.ndarray        # [N, 64] float32 playback features, all train dances back to back
    contacts: np.ndarray        # [N, 2] bool
    trajectory: np.ndarray      # [N, 6] future root positions (x, z) at TRAJECTORY_FRAMES
    dance_of_frame: np.ndarray  # [N] int
    beat_frame: np.ndarray      # [B] float: global frame position of each beat
    beat_dance: np.ndarray      # [B] int
    beat_style: np.ndarray      # [B] int, index into meta["styles"]
    beat_period: np.ndarray     # [B] s, to the next beat
    beat_match: np.ndarray      # [B, 28] raw matching vector at the beat frame
    beat_music: np.ndarray      # [B, 16] MusicSummary at the beat frame
    beat_energy: np.ndarray     # [B] z-scored (within style) limb speed over the clip
    beat_hit: np.ndarray        # [B] 0..1: how squarely the stretch from this beat stops on its beats
    beat_next_pose: np.ndarray  # [B, 64] features at the next beat
    has_next: np.ndarray        # [B] bool: the next beat is in the same dance
    beat_bar: np.ndarray        # [B] 1..meter: the beat's place in its bar (0: the dance has no bars)
    beat_copy: np.ndarray       # [B] int: the captured motion of the clip (`copy_groups`)
    pose_mean: np.ndarray       # [64] the planners' pose normalisation (train statistics)
    pose_std: np.ndarray        # [64]
    match_scale: np.ndarray     # [28] per-dim scale: each group's spread over the database
    music_mean: np.ndarray      # [16]
    music_std: np.ndarray       # [16]

    ARRAYS = ("features", "contacts", "trajectory", "dance_of_frame", "beat_frame", "beat_dance",
              "beat_style", "beat_period", "beat_match", "beat_music", "beat_energy", "beat_hit",
              "beat_next_pose", "has_next", "beat_bar", "beat_copy", "pose_mean", "pose_std", "match_scale",
              "music_mean", "music_std")

    @property
    def styles(self) -> list[str]:
        return list(self.meta["styles"])

    @property
    def dance_ids(self) -> list[str]:
        return list(self.meta["dance_ids"])

    def save(self, path: Path) -> None:
        """Writes PATH (.npz) and its metadata beside it (.json, with the npz's sha256)."""
        arrays = {name: getattr(self, name) for name in self.ARRAYS}
        arrays["features"] = arrays["features"].astype(np.float16)  # 0.06 deg per link: invisible
        arrays["trajectory"] = arrays["trajectory"].astype(np.float16)
        with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as archive:  # a fixed date: same bytes
            for name, array in arrays.items():                                 # for the same arrays
                entry = zipfile.ZipInfo(name + ".npy", (1980, 1, 1, 0, 0, 0))
                entry.compress_type = zipfile.ZIP_DEFLATED
                with archive.open(entry, "w", force_zip64=True) as out:
                    np.lib.format.write_array(out, np.ascontiguousarray(array), allow_pickle=False)
        meta = dict(self.meta, format=FORMAT, sha256=hashlib.sha256(path.read_bytes()).hexdigest())
        path.with_suffix(".json").write_text(json.dumps(meta, indent=1) + "\n")

    @classmethod
    def load(cls, path: str | Path = DEFAULT_DATABASE,
             skeleton: Skeleton | None = None) -> "MotionDatabase":
        path = Path(path)
        meta_path = path.with_suffix(".json")
        if not path.is_file() or not meta_path.is_file():
            raise MotionDatabaseError(f"motion database not found: {path} (and {meta_path.name}); "
                                      f"build it with `python -m models.build_motion_db`")
        try:
            meta = json.loads(meta_path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as error:
            raise MotionDatabaseError(f"corrupt motion database metadata {meta_path}: {error}") from None
        if not isinstance(meta, dict) or meta.get("format") != FORMAT:
            raise MotionDatabaseError(f"{meta_path} is not a {FORMAT} description (an older "
                                      f"database? rebuild it with `python -m models.build_motion_db`)")
        if hashlib.sha256(path.read_bytes()).hexdigest() != meta.get("sha256"):
            raise MotionDatabaseError(f"corrupt motion database {path}: sha256 does not match "
                                      f"{meta_path.name}")
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {name: data[name] for name in cls.ARRAYS}
        except (KeyError, ValueError, OSError) as error:
            raise MotionDatabaseError(f"corrupt motion database {path}: {error}") from None
        arrays["features"] = arrays["features"].astype(np.float32)
        arrays["trajectory"] = arrays["trajectory"].astype(np.float32)
        db = cls(meta, **arrays)
        beats = len(db.beat_frame)
        motions = db.beat_copy
        if db.features.shape[1:] != (FEATURES,) or len(db.beat_next_pose) != beats or \
                motions.shape != (beats,) or (beats and not 0 <= motions.min() <= motions.max() < beats):
            raise MotionDatabaseError(f"motion database {path} has the wrong array shapes")
        if skeleton is not None and not np.allclose(meta["link_lengths"], skeleton.lengths, atol=1e-4):
            raise MotionDatabaseError(f"motion database {path} was built for other link lengths than "
                                      f"the dance model's skeleton")
        return db
