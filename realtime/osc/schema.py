"""THE OSC address table of Choreo: what the feed sends and what the control port accepts.

Everything a stage tool sees over OSC is defined in this file: `FEED_ADDRESSES` and
`CONTROL_ADDRESSES` are the tables (docs/osc.md prints them), and the schema classes below are the
only code that turns a `FeedFrame` into bytes. `P` is the prefix (default `/choreo`).

Units and frames: positions in metres, y up, right-handed, joint order of skeleton.json
(`JOINT_NAMES`, the table in `realtime.skeleton`). Time in seconds since the stream started.
Every packet is ≤ `MAX_PACKET_BYTES`; a frame that needs more is split into several bundles with
the same timetag, each opening with `P/frame` so the parts can be matched.

Orientations (optional, `orientations=True`): one unit quaternion per bone, (x, y, z, w) order,
in world axes. Bone k is the one ending at joint k (k = 1..20, parent from `PARENTS`). The
quaternion is the shortest-arc rotation taking the bone's rest direction to its current
direction. Rest pose (`REST_DIRECTIONS`): a T-pose facing +z with y up, so the dancer's left is
+x: trunk and head bones point +y, left arm and pelvis→left hip +x, right ones -x, legs -y,
ankle→toe +z, ankle→heel -z. Positions cannot show a twist about a bone's own axis, so the
quaternion carries none (swing only).
"""
from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

from realtime.osc.codec import FloatMessage, encode_message, osc_string, pack_bundles
from realtime.skeleton import JOINT_NAMES, N_JOINTS, PARENTS

MAX_PACKET_BYTES = 1200
DEFAULT_PREFIX = "/choreo"

STYLES: tuple[str, ...] = ("cha-cha", "rumba", "tango", "waltz")

_UP, _DOWN, _LEFT, _RIGHT, _FORWARD, _BACK = (0, 1, 0), (0, -1, 0), (1, 0, 0), (-1, 0, 0), (0, 0, 1), (0, 0, -1)
REST_DIRECTIONS: dict[str, tuple[int, int, int]] = {  # rest direction of the bone ending at each joint
    "spine": _UP, "head": _UP,
    "L_shoulder": _LEFT, "L_elbow": _LEFT, "L_forearm": _LEFT, "L_hand": _LEFT,
    "R_shoulder": _RIGHT, "R_elbow": _RIGHT, "R_forearm": _RIGHT, "R_hand": _RIGHT,
    "L_hip": _LEFT, "L_knee": _DOWN, "L_ankle": _DOWN, "L_heel": _BACK, "L_toe": _FORWARD,
    "R_hip": _RIGHT, "R_knee": _DOWN, "R_ankle": _DOWN, "R_heel": _BACK, "R_toe": _FORWARD,
}
BONE_JOINTS: tuple[int, ...] = tuple(range(1, N_JOINTS))  # bone k ends at joint k

# (address, type tags, arguments, when / which schemas). P = prefix.
FEED_ADDRESSES: tuple[tuple[str, str, str, str], ...] = (
    ("P/frame", "if", "frame index, time in s since start", "every frame, all schemas; opens every bundle"),
    ("P/pose", "f×63", "x y z of the 21 joints, skeleton.json order (m, y up)", "every frame, `flat`"),
    ("P/joint/<name>", "fff", "x y z of one joint (m, y up)", "every frame, 21 messages, `joints`"),
    ("/joint", "sifff", "joint name, user (1), x y z — OSCeleton layout, no prefix", "every frame, 21 messages, `osceleton`"),
    ("P/beat", "iff", "beat index, tempo in BPM, confidence 0..1", "only on frames where a beat fires"),
    ("P/bar", "ii", "the beat in the bar (1 = downbeat .. meter), meter (beats per bar: 3 or 4)", "with each beat, when the bar is known"),
    ("P/phase", "f", "beat phase 0..1 (0 = on the beat)", "every frame"),
    ("P/tempo", "f", "current tempo estimate in BPM (0 = none yet)", "every frame"),
    ("P/style", "s", "dominant style: cha-cha, rumba, tango or waltz", "every frame"),
    ("P/style/weights", "ffff", "blend weight of cha-cha rumba tango waltz (sum 1)", "every frame"),
    ("P/orient", "f×80", "20 bone quaternions x y z w, bones ending at joints 1..20", "with orientations, `flat`"),
    ("P/orient/<name>", "ffff", "quaternion x y z w of the bone ending at joint `<name>`", "with orientations, `joints`/`osceleton`"),
)

# (address, type tags accepted, range, effect). Numbers may come as i or f (d and h are accepted too).
CONTROL_ADDRESSES: tuple[tuple[str, str, str, str], ...] = (
    ("P/style", "s", "cha-cha, rumba, tango, waltz (case, - and _ ignored)", "dance this style only (weights one-hot)"),
    ("P/style/<name>", "i or f", "0..1", "raw weight of one style (others kept); blend = weights / their sum; all-zero refused"),
    ("P/style/weights", "4 × (i or f)", "each 0..1, sum > 0", "all four blend weights, order cha-cha rumba tango waltz"),
    ("P/style/auto", "any (or none)", "any argument", "hand the style back to the music (the recogniser; the default); any P/style command takes it again"),
    ("P/energy", "i or f", "0..2 (1 = as trained)", "movement amplitude / liveliness"),
    ("P/hold", "i, f, T or F", "0..1 (≥ 0.5 = on) or T/F", "1 freezes the pose (the feed keeps sending), 0 releases"),
    ("P/reset", "none, T, i or f", "no argument, T, or ≥ 0.5 (0/F = button release, ignored)", "restart the dancer from its rest state"),
    ("P/tempo/double", "none, T, i or f", "no argument, T, or ≥ 0.5 (0/F = button release, ignored)", "dance at twice the tempo heard (the tracker holds that level as the music drifts); refused above 270 BPM"),
    ("P/tempo/half", "none, T, i or f", "no argument, T, or ≥ 0.5 (0/F = button release, ignored)", "dance at half the tempo heard, held the same way; refused below 50 BPM"),
    ("P/tempo/auto", "any (or none)", "any argument", "hand the metrical level back to the tracker (so do P/song and a long silence)"),
    ("P/song", "none, T, i or f", "no argument, T, or ≥ 0.5 (0/F = button release, ignored)", "a new song starts (a DJ's track change with no pause): the style recogniser listens afresh, as after 3 s of silence, and keeps dancing its style until the new song decides it (docs/style.md); a tempo level set by hand is handed back"),
    ("P/seed", "i (or integral f)", "0..2147483647", "reseed the dance sampler"),
    ("P/link/follow", "i, f, T or F", "0..1 (≥ 0.5 = on) or T/F", "with `--link`/`--link-follow`: 1 dances to the Ableton Link session's beat, 0 to the tracker's (docs/stage-sync.md)"),
)


@dataclass(frozen=True)
class BeatEvent:
    """A beat that fired on this frame."""

    index: int
    bpm: float
    confidence: float
    bar_position: int = 0  # 1 on the downbeat .. meter; 0: not known (no P/bar is sent)
    meter: int = 0  # beats per bar


@dataclass(frozen=True)
class FeedFrame:
    """What the feed publishes for one output frame."""

    index: int
    time: float
    pose: np.ndarray  # float32 [21, 3], metres, y up
    beat: BeatEvent | None = None
    phase: float = 0.0
    tempo: float = 0.0
    style: str = STYLES[0]
    style_weights: tuple[float, float, float, float] | None = None  # None: one-hot on `style`


def _quaternion_operators() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Constant matrices so bone_quaternions is a few matrix-vector products per frame.

    bones = DIFF @ pose (flat); for unit directions d, the unnormalised shortest-arc quaternion is
    (rest × d, 1 + rest·d), linear in d: QUAT @ d + W_ONE. HALF_TURN: an axis ⟂ rest per bone.
    """
    n_bones = len(BONE_JOINTS)
    diff = np.zeros((3 * n_bones, 3 * N_JOINTS))
    quat = np.zeros((4 * n_bones, 3 * n_bones))
    half_turn = np.zeros((n_bones, 4))
    for k, joint in enumerate(BONE_JOINTS):
        r = np.array(REST_DIRECTIONS[JOINT_NAMES[joint]], dtype=np.float64)
        for axis in range(3):
            diff[3 * k + axis, 3 * joint + axis] = 1.0
            diff[3 * k + axis, 3 * PARENTS[joint] + axis] = -1.0
        quat[4 * k:4 * k + 3, 3 * k:3 * k + 3] = [[0, -r[2], r[1]], [r[2], 0, -r[0]], [-r[1], r[0], 0]]
        quat[4 * k + 3, 3 * k:3 * k + 3] = r
        helper = np.array([1.0, 0.0, 0.0]) if abs(r[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        axis_vector = np.cross(r, helper)
        half_turn[k, :3] = axis_vector / np.linalg.norm(axis_vector)
    w_one = np.tile([0.0, 0.0, 0.0, 1.0], n_bones)
    return diff, quat, w_one, half_turn


_DIFF, _QUAT, _W_ONE, _HALF_TURN = _quaternion_operators()
_IDENTITY = np.array([0.0, 0.0, 0.0, 1.0])


def bone_quaternions(pose: np.ndarray) -> np.ndarray:
    """Float32 [20, 4] (x, y, z, w): shortest-arc rotation from each bone's rest direction to now.

    A zero-length bone gets the identity; an exactly reversed bone a half turn about an axis
    perpendicular to the rest direction.
    """
    bones = (_DIFF @ np.asarray(pose, dtype=np.float64).reshape(-1)).reshape(-1, 3)
    lengths = np.sqrt(np.einsum("ij,ij->i", bones, bones))
    directions = bones / np.maximum(lengths, 1e-9)[:, None]
    quats = (_QUAT @ directions.reshape(-1) + _W_ONE).reshape(-1, 4)
    norms = np.sqrt(np.einsum("ij,ij->i", quats, quats))
    quats /= np.maximum(norms, 1e-12)[:, None]
    degenerate = lengths < 1e-9
    reversed_bone = norms < 1e-6
    if degenerate.any() or reversed_bone.any():
        quats[reversed_bone] = _HALF_TURN[reversed_bone]
        quats[degenerate] = _IDENTITY
    return quats.astype(np.float32)


def rotate(quats: np.ndarray, vectors: np.ndarray) -> np.ndarray:
    """Rotate vectors [n, 3] by unit quaternions [n, 4] (x, y, z, w); for tests and receivers."""
    axis, w = quats[:, :3], quats[:, 3:]
    t = 2.0 * np.cross(axis, vectors)
    return vectors + w * t + np.cross(axis, t)


class FeedSchema:
    """Base: the per-frame messages every schema shares; subclasses add the pose messages."""

    name = ""

    def __init__(self, prefix: str = DEFAULT_PREFIX, orientations: bool = False,
                 max_packet_bytes: int = MAX_PACKET_BYTES) -> None:
        prefix = prefix.rstrip("/")
        if prefix and (not prefix.startswith("/") or " " in prefix or "#" in prefix):
            raise ValueError(f"OSC prefix must look like /word[/word...]: {prefix!r}")
        self.prefix = prefix
        self.orientations = orientations
        self.max_packet_bytes = max_packet_bytes
        self._frame_header = osc_string(f"{prefix}/frame") + osc_string(",if")
        self._beat_header = osc_string(f"{prefix}/beat") + osc_string(",iff")
        self._bar_header = osc_string(f"{prefix}/bar") + osc_string(",ii")
        self._phase_tempo = (osc_string(f"{prefix}/phase") + osc_string(",f"),
                             osc_string(f"{prefix}/tempo") + osc_string(",f"))
        self._weights = FloatMessage(f"{prefix}/style/weights", len(STYLES))
        self._style_messages = {style: encode_message(f"{prefix}/style", "s", (style,)) for style in STYLES}
        self._orient_headers = [osc_string(f"{prefix}/orient/{JOINT_NAMES[j]}") + osc_string(",ffff")
                                for j in BONE_JOINTS]

    def encode(self, frame: FeedFrame, timetag: int) -> list[bytes]:
        """The bundle(s) for one frame, each ≤ max_packet_bytes, all with `timetag`."""
        pose = np.asarray(frame.pose, dtype=np.float32)
        if pose.shape != (N_JOINTS, 3):
            raise ValueError(f"pose must be [{N_JOINTS}, 3], got {list(pose.shape)}")
        if frame.style not in self._style_messages:
            raise ValueError(f"unknown style {frame.style!r}; expected one of {', '.join(STYLES)}")
        lead = self._frame_header + struct.pack(">if", frame.index, frame.time)
        elements = self._pose_messages(pose)
        if frame.beat is not None:
            elements.append(self._beat_header + struct.pack(
                ">iff", frame.beat.index, frame.beat.bpm, frame.beat.confidence))
            if frame.beat.bar_position:
                elements.append(self._bar_header + struct.pack(">ii", frame.beat.bar_position, frame.beat.meter))
        elements.append(self._phase_tempo[0] + struct.pack(">f", frame.phase))
        elements.append(self._phase_tempo[1] + struct.pack(">f", frame.tempo))
        elements.append(self._style_messages[frame.style])
        weights = frame.style_weights
        if weights is None:
            weights = tuple(float(style == frame.style) for style in STYLES)
        elements.append(self._weights.encode(np.asarray(weights, dtype=np.float32)))
        if self.orientations:
            elements.extend(self._orientation_messages(bone_quaternions(pose)))
        return pack_bundles(timetag, elements, self.max_packet_bytes, lead=lead)

    def _pose_messages(self, pose: np.ndarray) -> list[bytes]:
        raise NotImplementedError

    def _orientation_messages(self, quats: np.ndarray) -> list[bytes]:
        """Default: one P/orient/<name> ffff per bone."""
        raw = quats.astype(">f4").tobytes()
        return [header + raw[16 * k:16 * k + 16] for k, header in enumerate(self._orient_headers)]



class FlatSchema(FeedSchema):
    """Default: the whole pose as one P/pose message of 63 floats (one bundle per frame)."""

    name = "flat"

    def __init__(self, prefix: str = DEFAULT_PREFIX, orientations: bool = False,
                 max_packet_bytes: int = MAX_PACKET_BYTES) -> None:
        super().__init__(prefix, orientations, max_packet_bytes)
        self._pose = FloatMessage(f"{self.prefix}/pose", 3 * N_JOINTS)
        self._orient = FloatMessage(f"{self.prefix}/orient", 4 * len(BONE_JOINTS))

    def _pose_messages(self, pose: np.ndarray) -> list[bytes]:
        return [self._pose.encode(pose)]

    def _orientation_messages(self, quats: np.ndarray) -> list[bytes]:
        return [self._orient.encode(quats)]


class JointsSchema(FeedSchema):
    """One P/joint/<name> x y z message per joint (easy to route per joint in a patch)."""

    name = "joints"

    def __init__(self, prefix: str = DEFAULT_PREFIX, orientations: bool = False,
                 max_packet_bytes: int = MAX_PACKET_BYTES) -> None:
        super().__init__(prefix, orientations, max_packet_bytes)
        self._joint_headers = [osc_string(f"{self.prefix}/joint/{name}") + osc_string(",fff") for name in JOINT_NAMES]

    def _pose_messages(self, pose: np.ndarray) -> list[bytes]:
        raw = pose.astype(">f4").tobytes()
        return [header + raw[12 * j:12 * j + 12] for j, header in enumerate(self._joint_headers)]


class OsceletonSchema(FeedSchema):
    """OSCeleton's `/joint s i f f f` (name, user, x, y, z), unprefixed, with our joint names."""

    name = "osceleton"

    def __init__(self, prefix: str = DEFAULT_PREFIX, orientations: bool = False,
                 max_packet_bytes: int = MAX_PACKET_BYTES, user: int = 1) -> None:
        super().__init__(prefix, orientations, max_packet_bytes)
        self._joint_headers = [osc_string("/joint") + osc_string(",sifff") + osc_string(name) + struct.pack(">i", user)
                               for name in JOINT_NAMES]

    def _pose_messages(self, pose: np.ndarray) -> list[bytes]:
        raw = pose.astype(">f4").tobytes()
        return [header + raw[12 * j:12 * j + 12] for j, header in enumerate(self._joint_headers)]


SCHEMAS: dict[str, type[FeedSchema]] = {cls.name: cls for cls in (FlatSchema, JointsSchema, OsceletonSchema)}


def make_schema(name: str, prefix: str = DEFAULT_PREFIX, orientations: bool = False) -> FeedSchema:
    """The schema called `name` (flat, joints, osceleton); a ValueError names the choices."""
    if name not in SCHEMAS:
        raise ValueError(f"unknown OSC schema {name!r}; choose one of {', '.join(SCHEMAS)}")
    return SCHEMAS[name](prefix=prefix, orientations=orientations)


def address_tables_markdown(prefix: str = DEFAULT_PREFIX) -> str:
    """Both tables as markdown (for docs/osc.md): `python -m realtime.osc.schema`."""
    lines = ["**Feed** (Choreo → you)", "", "| address | types | arguments | sent |", "|---|---|---|---|"]
    lines += [f"| `{a.replace('P/', prefix + '/')}` | `{t}` | {args} | {when} |" for a, t, args, when in FEED_ADDRESSES]
    lines += ["", "**Control** (you → Choreo)", "", "| address | types | range | effect |", "|---|---|---|---|"]
    lines += [f"| `{a.replace('P/', prefix + '/')}` | `{t}` | {r} | {e} |" for a, t, r, e in CONTROL_ADDRESSES]
    return "\n".join(lines)


if __name__ == "__main__":
    print(address_tables_markdown())
