"""BVH export: the dance as a motion-capture file for Blender, MotionBuilder, Unity or Maya.

BVH is the one skeletal-animation file every 3D tool imports, so a dance can be rendered, retargeted
or edited there. The file holds skeleton.json's tree (`realtime.skeleton`) with the dance model's
fixed link lengths as OFFSETs, in centimetres, y up, the dancer facing +z, and one MOTION line per
frame at the model's fps. The rest pose is the T-pose of the OSC orientations (`REST_DIRECTIONS`),
and a joint's rotation is the shortest-arc swing of its link from that rest direction
(`bone_quaternions`, the feed's own orientations), so the joint positions come back exactly; the
poses carry no twist about a link's own axis and neither does the file.

A BVH joint turns all of its children together, but the pelvis, the spine and the ankles each
have several links that move on their own; each link after the first therefore hangs from an
extra joint `<parent>_to_<child>` at the parent's position (zero OFFSET) that turns that link
alone. Every skeleton joint keeps its name, so a reader finds all 21 where the pose has them.
Channels: the root `Xposition Yposition Zposition`, every joint `Zrotation Xrotation Yrotation`
(degrees, parent-from-child rotation Rz·Rx·Ry); the ROOT OFFSET is zero, so the root's position
channels are the pelvis position under either reading of them.

    python -m realtime.bvh POSES.npy --out dance.bvh [--model models/lstm_mdn.onnx] [--verify]

`--verify` reads the file back with a parser Choreo did not write (bvhio, a dev dependency) and
prints the largest distance between a joint there and in the poses.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from realtime.osc.schema import REST_DIRECTIONS, bone_quaternions
from realtime.skeleton import JOINT_NAMES, N_JOINTS, PARENTS

CM_PER_M = 100.0
END_SITE_CM = 5.0  # a leaf joint's end site, along its link, so the leaf bone has a length in a 3D tool
_COUNT_WIDTH = 10  # the frame count is rewritten in place: a fixed-width field


@dataclass(frozen=True)
class BvhNode:
    """One BVH joint. `bone` is the skeleton joint whose link this node turns (None: a leaf)."""

    name: str
    parent: int                          # node index, -1 for the root
    offset: tuple[float, float, float]   # cm from the parent node in the rest pose (world axes)
    bone: int | None


class BvhRig:
    """The BVH hierarchy of the 21-joint skeleton with fixed link lengths, and pose -> channels."""

    def __init__(self, lengths_m: tuple[float, ...] | np.ndarray) -> None:
        lengths = np.asarray(lengths_m, dtype=np.float64).reshape(-1)
        if lengths.shape != (N_JOINTS - 1,) or not np.all(np.isfinite(lengths)) or np.any(lengths <= 0):
            raise ValueError(f"a BVH rig needs {N_JOINTS - 1} positive link lengths")
        self.lengths_m = lengths
        children = [[c for c in range(N_JOINTS) if PARENTS[c] == p] for p in range(N_JOINTS)]
        self.nodes: list[BvhNode] = []
        self.joint_node = [0] * N_JOINTS  # node index of each skeleton joint

        def add(joint: int, parent: int, offset: tuple[float, float, float]) -> None:
            kids = children[joint]
            here = len(self.nodes)
            self.joint_node[joint] = here
            self.nodes.append(BvhNode(JOINT_NAMES[joint], parent, offset, kids[0] if kids else None))
            for k, child in enumerate(kids):
                holder = here
                if k:  # a further link: its own zero-offset joint, so it turns alone
                    holder = len(self.nodes)
                    self.nodes.append(BvhNode(f"{JOINT_NAMES[joint]}_to_{JOINT_NAMES[child]}", here,
                                              (0.0, 0.0, 0.0), child))
                add(child, holder, self._rest_link(child))

        add(0, -1, (0.0, 0.0, 0.0))
        self._parent = np.array([n.parent for n in self.nodes])
        # world rotation of node i = that of quaternion row _source[i] (bone k ends at joint k + 1);
        # a leaf turns with its parent node.
        source = []
        for node in self.nodes:
            source.append(node.bone - 1 if node.bone is not None else source[node.parent])
        self._source = np.array(source)

    def _rest_link(self, joint: int) -> tuple[float, float, float]:
        direction = np.asarray(REST_DIRECTIONS[JOINT_NAMES[joint]], dtype=np.float64)
        return tuple(float(v) for v in direction * self.lengths_m[joint - 1] * CM_PER_M)

    @property
    def channel_count(self) -> int:
        return 3 + 3 * len(self.nodes)

    def hierarchy(self) -> str:
        """The HIERARCHY section."""
        kids: list[list[int]] = [[] for _ in self.nodes]
        for i, node in enumerate(self.nodes[1:], 1):
            kids[node.parent].append(i)
        lines = ["HIERARCHY"]

        def write(i: int, depth: int) -> None:
            node, pad = self.nodes[i], "  " * depth
            lines.append(f"{pad}{'ROOT' if i == 0 else 'JOINT'} {node.name}")
            lines.append(f"{pad}{{")
            lines.append(f"{pad}  OFFSET {_numbers(node.offset)}")
            position = "Xposition Yposition Zposition " if i == 0 else ""
            lines.append(f"{pad}  CHANNELS {6 if i == 0 else 3} {position}Zrotation Xrotation Yrotation")
            for child in kids[i]:
                write(child, depth + 1)
            if not kids[i]:
                direction = np.asarray(REST_DIRECTIONS[node.name], dtype=np.float64)
                lines.extend([f"{pad}  End Site", f"{pad}  {{",
                              f"{pad}    OFFSET {_numbers(direction * END_SITE_CM)}", f"{pad}  }}"])
            lines.append(f"{pad}}}")

        write(0, 0)
        return "\n".join(lines) + "\n"

    def channels(self, pose: np.ndarray) -> np.ndarray:
        """Pose [21, 3] (metres, y up) -> one MOTION row [channel_count]: cm and degrees."""
        pose = np.asarray(pose, dtype=np.float64)
        world = _matrices(bone_quaternions(pose).astype(np.float64))[self._source]  # [nodes, 3, 3]
        parent_world = np.where((self._parent >= 0)[:, None, None], world[np.maximum(self._parent, 0)],
                                np.eye(3))
        local = np.einsum("nji,njk->nik", parent_world, world)  # parent^T @ node
        row = np.empty(self.channel_count)
        row[:3] = pose[0] * CM_PER_M
        row[3:] = _euler_zxy_degrees(local).reshape(-1)
        return row


def _numbers(values) -> str:
    return " ".join(f"{float(v):.6f}" for v in values)


def _matrices(quats: np.ndarray) -> np.ndarray:
    """Unit quaternions [n, 4] (x, y, z, w) -> rotation matrices [n, 3, 3]."""
    x, y, z, w = quats.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1)], -2)


def _euler_zxy_degrees(m: np.ndarray) -> np.ndarray:
    """Rotation matrices [n, 3, 3] = Rz(a) Rx(b) Ry(c) -> [n, 3] (a, b, c) degrees, BVH's ZXY order."""
    b = np.arcsin(np.clip(m[:, 2, 1], -1.0, 1.0))
    a = np.arctan2(-m[:, 0, 1], m[:, 1, 1])
    c = np.arctan2(-m[:, 2, 0], m[:, 2, 2])
    locked = np.abs(m[:, 2, 1]) > 1 - 1e-9  # gimbal lock: put the whole turn about z
    a = np.where(locked, np.arctan2(m[:, 1, 0], m[:, 0, 0]), a)
    c = np.where(locked, 0.0, c)
    return np.degrees(np.stack([a, b, c], -1))


class BvhWriter:
    """Writes poses to a .bvh file as they come, for live shows and offline files alike.

    The header goes first and one MOTION line per `process`; the frame count is a fixed-width field
    rewritten in place each second of frames (and on close), so the file is readable while the show
    runs and after it is killed. A pose with a NaN or inf repeats the previous frame (the show goes
    on; counted in `held`).
    """

    def __init__(self, path: str | Path, rig: BvhRig, fps: int) -> None:
        self.path = Path(path)
        self.rig = rig
        self.fps = fps
        self._file = open(self.path, "wb")  # noqa: SIM115 - open for the whole show, closed in close()
        head = rig.hierarchy() + "MOTION\nFrames: "
        self._count_at = len(head.encode())
        tail = f"{0:<{_COUNT_WIDTH}d}\nFrame Time: {1.0 / fps:.6f}\n"
        self._file.write((head + tail).encode())
        self._motion_at = self._file.tell()
        self.reset()

    def reset(self) -> None:
        """Start the motion over: no frames, header kept."""
        self._file.seek(self._motion_at)
        self._file.truncate()
        self.frames = 0
        self.held = 0
        self._last: np.ndarray | None = None
        self._write_count()

    def process(self, pose: np.ndarray) -> None:
        pose = np.asarray(pose)
        if np.all(np.isfinite(pose)):
            self._last = self.rig.channels(pose)
        else:
            self.held += 1
            if self._last is None:
                self._last = np.zeros(self.rig.channel_count)
        self._file.write((" ".join(f"{v:.4f}" for v in self._last) + "\n").encode())
        self.frames += 1
        if self.frames % self.fps == 0:
            self._write_count()

    def _write_count(self) -> None:
        end = self._file.tell()
        self._file.seek(self._count_at)
        self._file.write(f"{self.frames:<{_COUNT_WIDTH}d}".encode())
        self._file.seek(end)
        self._file.flush()

    def close(self) -> None:
        if not self._file.closed:
            self._write_count()
            self._file.close()


class BvhSink:
    """The app's `--bvh FILE`: every ShowFrame's pose into a BvhWriter."""

    def __init__(self, writer: BvhWriter) -> None:
        self.writer = writer

    def process(self, frame) -> None:
        self.writer.process(frame.pose)

    def close(self) -> None:
        self.writer.close()


def model_lengths(model: Path) -> tuple[float, ...]:
    """The fixed link lengths (metres) a dance model dances with, from its metadata."""
    from realtime.dance.runtime import load_metadata
    from realtime.pose import Skeleton

    lengths = Skeleton.from_dict(load_metadata(Path(model))["skeleton"]).lengths
    if lengths is None:
        raise ValueError(f"{model}: the metadata has no link lengths")
    return lengths


def convert(poses: np.ndarray, lengths_m: tuple[float, ...], out: Path, fps: int) -> int:
    """Poses [T, 21, 3] -> a .bvh file; returns the frames written.

    Bone lengths are fixed in a BVH: poses whose links differ from the rig's by more than 1 cm
    (danced by another model) would not come back where they were, so they are refused."""
    rig = BvhRig(lengths_m)
    finite = np.all(np.isfinite(poses), axis=(1, 2))
    if finite.any():
        links = poses[finite][:, 1:] - poses[finite][:, list(PARENTS[1:])]
        error_cm = np.abs(np.linalg.norm(links, axis=-1) - rig.lengths_m).max() * CM_PER_M
        if error_cm > 1.0:
            raise ValueError(f"the poses' link lengths differ from the model's by up to {error_cm:.1f} cm; "
                             "pass the --model that danced them")
    writer = BvhWriter(out, rig, fps)
    try:
        for pose in poses:
            writer.process(pose)
    finally:
        writer.close()
    return writer.frames


def verify(path: Path, poses: np.ndarray) -> float:
    """Largest joint distance (cm) between the poses and the file as bvhio reads it."""
    try:
        import bvhio
    except ImportError:
        raise ValueError("--verify needs bvhio: pip install bvhio") from None
    root = bvhio.readAsHierarchy(str(path))
    joints = {joint.Name: joint for joint, _, _ in root.layout()}
    worst = 0.0
    for frame, pose in enumerate(poses):
        root.loadPose(frame)
        read = np.array([list(joints[name].PositionWorld) for name in JOINT_NAMES])
        if np.all(np.isfinite(pose)):
            worst = max(worst, float(np.linalg.norm(read - pose * CM_PER_M, axis=-1).max()))
    return worst


def main(argv: list[str] | None = None) -> int:
    from realtime.dance import DEFAULT_MODEL, DanceModelError

    parser = argparse.ArgumentParser(prog="python -m realtime.bvh",
                                     description="Write a dance (poses.npy from --out) as a BVH file.")
    parser.add_argument("poses", type=Path, help="poses.npy: [frames, 21, 3] metres, y up")
    parser.add_argument("--out", type=Path, required=True, help="the .bvh file to write")
    parser.add_argument("--model", type=Path, default=DEFAULT_MODEL,
                        help="the dance model that danced them (its link lengths; default the shipped one)")
    parser.add_argument("--fps", type=int, default=25, help="frame rate of the poses (default 25, the model's)")
    parser.add_argument("--verify", action="store_true",
                        help="read the file back with bvhio and print the largest joint error")
    args = parser.parse_args(argv)
    try:
        if not 1 <= args.fps <= 240:
            raise ValueError(f"--fps {args.fps} is out of range (1..240)")
        poses = np.load(args.poses, allow_pickle=False)
        if poses.ndim != 3 or poses.shape[1:] != (N_JOINTS, 3):
            raise ValueError(f"{args.poses}: expected poses [frames, {N_JOINTS}, 3], got {list(poses.shape)}")
        lengths = model_lengths(args.model)
        frames = convert(poses.astype(np.float64), lengths, args.out, args.fps)
        worst = verify(args.out, poses.astype(np.float64)) if args.verify else None
    except (OSError, ValueError, DanceModelError) as error:
        print(f"realtime.bvh: error: {error}", file=sys.stderr)
        return 2
    print(f"{args.out}: {frames} frames ({frames / args.fps:.2f} s at {args.fps} fps), "
          f"{len(BvhRig(lengths).nodes)} joints, centimetres")
    if worst is not None:
        print(f"read back by bvhio: largest joint error {worst:.4f} cm")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
