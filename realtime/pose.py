"""Skeleton and pose representation shared by training and the live runtime (numpy only).

A pose is encoded so that bone lengths are exact by construction (DanceAnyWay): the 20 parent->child
links are unit vectors on a fixed skeleton whose lengths are the training set's mean link lengths.
The body is expressed in its own heading frame (facing +z), and the root's motion is carried as
height, horizontal velocity and turn rate, so the dancer travels and turns the floor like the data.

Feature layout per frame (FEATURES = 64):
  [0:60]  unit vectors of the links child j = 1..20 (parent -> child), heading frame of this frame
  [60]    pelvis height (m)
  [61:63] pelvis horizontal velocity (x, z), m/frame, in the heading frame of the previous frame
  [63]    heading change since the previous frame (rad/frame)
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from realtime.skeleton import BONES, JOINT_NAMES, PARENTS

N_LINKS = len(PARENTS) - 1
UNIT_SLICE = slice(0, 3 * N_LINKS)
HEIGHT = 3 * N_LINKS
VELOCITY = slice(HEIGHT + 1, HEIGHT + 3)
TURN = HEIGHT + 3
FEATURES = HEIGHT + 4


@dataclass(frozen=True)
class Skeleton:
    """Joint names, tree and drawing bones of skeleton.json, plus the fixed link lengths.

    The defaults are the canonical table of `realtime.skeleton`, so `Skeleton(lengths=...)` needs
    no data set; a dataset's skeleton.json or a model's metadata can still supply all fields.
    """

    joint_names: tuple[str, ...] = JOINT_NAMES
    parents: tuple[int, ...] = PARENTS
    bones: tuple[tuple[int, int], ...] = BONES
    lengths: tuple[float, ...] | None = None  # link length of joint j (j >= 1) to its parent, metres

    def __post_init__(self) -> None:
        if len(self.joint_names) != N_LINKS + 1 or len(self.parents) != N_LINKS + 1:
            raise ValueError(f"skeleton must have {N_LINKS + 1} joints, got {len(self.joint_names)}")
        if self.parents[0] != -1 or any(not 0 <= p < j for j, p in enumerate(self.parents) if j):
            raise ValueError("skeleton parents must be topologically ordered with joint 0 as root")
        if self.lengths is not None and len(self.lengths) != N_LINKS:
            raise ValueError(f"skeleton needs {N_LINKS} link lengths, got {len(self.lengths)}")

    def index(self, name: str) -> int:
        return self.joint_names.index(name)

    def with_lengths(self, lengths: np.ndarray) -> "Skeleton":
        return Skeleton(self.joint_names, self.parents, self.bones,
                        tuple(float(x) for x in np.asarray(lengths).reshape(-1)))

    def to_dict(self) -> dict:
        return {"joint_names": list(self.joint_names), "parents": list(self.parents),
                "bones": [list(b) for b in self.bones],
                "lengths": None if self.lengths is None else list(self.lengths)}

    @classmethod
    def from_dict(cls, data: dict) -> "Skeleton":
        lengths = data.get("lengths")
        return cls(tuple(data["joint_names"]), tuple(int(p) for p in data["parents"]),
                   tuple((int(a), int(b)) for a, b in data["bones"]),
                   None if lengths is None else tuple(float(x) for x in lengths))

    def ancestry(self) -> np.ndarray:
        """[21, 20] 0/1 matrix: joint j's offset from the root is the sum of the links on its path.

        Forward kinematics is then one matrix product, which works on numpy and torch arrays alike.
        """
        matrix = np.zeros((N_LINKS + 1, N_LINKS), dtype=np.float32)
        for joint in range(1, N_LINKS + 1):
            node = joint
            while node > 0:
                matrix[joint, node - 1] = 1.0
                node = self.parents[node]
        return matrix


def load_skeleton(path: str | Path) -> Skeleton:
    """Read a dataset skeleton.json (no link lengths: those come from the training data)."""
    data = json.loads(Path(path).read_text())
    return Skeleton(tuple(data["joint_names"]), tuple(int(p) for p in data["parents"]),
                    tuple((int(a), int(b)) for a, b in data["bones"]))


def link_vectors(positions: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    """[..., 20, 3] child minus parent for every link."""
    parents = np.asarray(skeleton.parents[1:])
    return positions[..., 1:, :] - positions[..., parents, :]


def mean_link_lengths(motions: list[np.ndarray], skeleton: Skeleton) -> np.ndarray:
    """Mean length of each link over every frame of the given dances."""
    total = np.zeros(N_LINKS)
    count = 0
    for motion in motions:
        total += np.linalg.norm(link_vectors(motion.astype(np.float64), skeleton), axis=-1).sum(0)
        count += motion.shape[0]
    return (total / count).astype(np.float32)


def rotation_y(angle: np.ndarray) -> np.ndarray:
    """[..., 3, 3] rotations about +y (right-handed): angle 0 faces +z."""
    c, s = np.cos(angle), np.sin(angle)
    zero, one = np.zeros_like(c), np.ones_like(c)
    return np.stack([np.stack([c, zero, s], -1), np.stack([zero, one, zero], -1),
                     np.stack([-s, zero, c], -1)], -2)


def heading(positions: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    """Facing angle about +y per frame: forward = left x up, left = L_hip - R_hip."""
    left = positions[..., skeleton.index("L_hip"), :] - positions[..., skeleton.index("R_hip"), :]
    # left x up with up = (0, 1, 0): (-left_z, 0, left_x)
    return np.arctan2(-left[..., 2], left[..., 0])


def wrap_angle(angle: np.ndarray) -> np.ndarray:
    return (angle + np.pi) % (2 * np.pi) - np.pi


def encode(positions: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    """World positions [T, 21, 3] (metres) -> features [T, 64] float32; frame 0 has zero motion."""
    positions = np.asarray(positions, dtype=np.float64)
    frames = positions.shape[0]
    theta = heading(positions, skeleton)
    to_body = rotation_y(-theta)                                    # [T, 3, 3]
    links = link_vectors(positions, skeleton)
    units = links / np.maximum(np.linalg.norm(links, axis=-1, keepdims=True), 1e-9)
    units_body = np.einsum("tij,tlj->tli", to_body, units)
    features = np.zeros((frames, FEATURES), dtype=np.float64)
    features[:, UNIT_SLICE] = units_body.reshape(frames, -1)
    root = positions[:, 0, :]
    features[:, HEIGHT] = root[:, 1]
    if frames > 1:
        step = root[1:] - root[:-1]
        step[:, 1] = 0.0
        local = np.einsum("tij,tj->ti", to_body[:-1], step)
        features[1:, VELOCITY] = local[:, [0, 2]]
        features[1:, TURN] = wrap_angle(theta[1:] - theta[:-1])
    return features.astype(np.float32)


def normalise_units(features):
    """Rescale the 20 link vectors to unit length; works on numpy and torch arrays."""
    units = features[..., UNIT_SLICE].reshape(features.shape[:-1] + (N_LINKS, 3))
    norm = ((units * units).sum(-1)[..., None] + 1e-12) ** 0.5
    return units / norm


def body_positions(features, lengths, ancestry):
    """Joint offsets from the pelvis in the body (heading) frame, [..., 21, 3].

    `lengths` [20] and `ancestry` [21, 20] must be the same array type as `features`
    (numpy or torch); this one function is the forward kinematics for runtime and losses.
    """
    links = normalise_units(features) * lengths[:, None]
    return ancestry @ links


class RootIntegrator:
    """Streaming forward kinematics: integrates turn rate and velocity into world positions.

    Frame-by-frame use in the runtime and whole-sequence use in `decode` share this one path.
    """

    def __init__(self, skeleton: Skeleton, start_xz=(0.0, 0.0), start_heading: float = 0.0) -> None:
        if skeleton.lengths is None:
            raise ValueError("forward kinematics needs a skeleton with link lengths")
        self.skeleton = skeleton
        self._lengths = np.asarray(skeleton.lengths, dtype=np.float64)
        self._ancestry = skeleton.ancestry().astype(np.float64)
        self._start = (np.asarray(start_xz, dtype=np.float64), float(start_heading))
        self.reset()

    def reset(self) -> None:
        self._x, self._z = (float(v) for v in self._start[0])
        self.theta = self._start[1]
        self._started = False

    @property
    def xz(self) -> np.ndarray:
        """The root's position on the floor (x, z), metres."""
        return np.array([self._x, self._z])

    def process(self, features: np.ndarray) -> np.ndarray:
        """One feature frame [64] -> world positions [21, 3] float32.

        Per-frame scalars use `math` (numpy's small-array overhead was a third of a frame's cost)."""
        if self._started:
            c, s = math.cos(self.theta), math.sin(self.theta)
            vx, vz = float(features[VELOCITY.start]), float(features[VELOCITY.start + 1])
            self._x += c * vx + s * vz  # rotation_y(theta) @ v
            self._z += -s * vx + c * vz
            self.theta = (self.theta + float(features[TURN]) + math.pi) % (2 * math.pi) - math.pi
        self._started = True
        c, s = math.cos(self.theta), math.sin(self.theta)
        to_world_t = np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])  # rotation_y(theta).T
        world = body_positions(features, self._lengths, self._ancestry) @ to_world_t
        world += (self._x, float(features[HEIGHT]), self._z)
        return world.astype(np.float32)


def decode(features: np.ndarray, skeleton: Skeleton, start_xz=(0.0, 0.0),
           start_heading: float = 0.0) -> np.ndarray:
    """Features [T, 64] -> world positions [T, 21, 3] float32 (metres, skeleton.json order)."""
    integrator = RootIntegrator(skeleton, start_xz, start_heading)
    return np.stack([integrator.process(frame) for frame in np.asarray(features)]) \
        if len(features) else np.zeros((0, N_LINKS + 1, 3), np.float32)
