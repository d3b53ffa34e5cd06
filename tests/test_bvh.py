"""BVH export, read back by a parser we did not write (bvhio, from PyPI) to the same joint positions."""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from realtime.bvh import BvhRig, BvhWriter, model_lengths
from realtime.dance import DEFAULT_MODEL
from realtime.skeleton import JOINT_NAMES, N_JOINTS, PARENTS

from conftest import REPO

bvhio = pytest.importorskip("bvhio", reason="bvhio is a dev dependency: pip install -e .[dev]")

LENGTHS = model_lengths(DEFAULT_MODEL)


def read_positions(path) -> tuple[np.ndarray, float]:
    """Every frame's 21 joint positions (cm) as bvhio computes them, and the frame time."""
    container = bvhio.readAsBvh(str(path))
    root = bvhio.readAsHierarchy(str(path))
    joints = {joint.Name: joint for joint, _, _ in root.layout()}
    frames = []
    for frame in range(container.FrameCount):
        root.loadPose(frame)
        frames.append([list(joints[name].PositionWorld) for name in JOINT_NAMES])
    return np.array(frames, dtype=np.float64).reshape(-1, N_JOINTS, 3), container.FrameTime


def random_poses(rng: np.random.Generator, frames: int) -> np.ndarray:
    """Poses on the model's fixed link lengths with every link pointing anywhere, the root anywhere."""
    directions = rng.standard_normal((frames, N_JOINTS - 1, 3))
    directions /= np.linalg.norm(directions, axis=-1, keepdims=True)
    directions[0] = [0.0, 1.0, 0.0]       # every link straight up: arms and legs reversed from rest
    directions[1] = [0.0, -1.0, 0.0]      # straight down: trunk and head reversed
    directions[2, :, :] = [0.0, 0.0, 1.0]  # all forward: a 90-degree turn about x (Euler gimbal lock)
    poses = np.zeros((frames, N_JOINTS, 3))
    poses[:, 0] = rng.uniform(-3, 3, (frames, 3))
    for joint in range(1, N_JOINTS):
        poses[:, joint] = poses[:, PARENTS[joint]] + directions[:, joint - 1] * LENGTHS[joint - 1]
    return poses


def test_any_pose_reads_back_within_a_millimetre(tmp_path):
    poses = random_poses(np.random.default_rng(3), 200)
    writer = BvhWriter(tmp_path / "any.bvh", BvhRig(LENGTHS), fps=25)
    for pose in poses:
        writer.process(pose)
    writer.close()
    positions, frame_time = read_positions(tmp_path / "any.bvh")
    assert positions.shape == poses.shape
    assert frame_time == pytest.approx(0.04)
    error_cm = np.linalg.norm(positions - poses * 100, axis=-1)
    assert error_cm.max() < 0.1


def test_the_app_writes_a_bvh_of_the_dance_it_danced(tmp_path):
    """--bvh as a frame sink beside --out: same frames, same positions within 1 cm."""
    bvh = tmp_path / "dance.bvh"
    result = subprocess.run(
        [sys.executable, "app.py", "--input", "demo", "--duration", "6", "--fast", "--headless",
         "--osc", "none", "--control-port", "0", "--out", str(tmp_path / "run"), "--bvh", str(bvh)],
        cwd=REPO, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert f"BVH: {bvh}" in result.stdout
    poses = np.load(tmp_path / "run" / "poses.npy")
    positions, frame_time = read_positions(bvh)
    assert frame_time == pytest.approx(1 / 25)
    assert positions.shape == poses.shape == (150, N_JOINTS, 3)
    assert np.linalg.norm(positions - poses * 100, axis=-1).max() < 1.0
    # The dance moves: a file of one held pose would pass the comparison above too.
    assert np.ptp(positions[:, JOINT_NAMES.index("L_hand")], axis=0).max() > 5.0


def test_the_cli_converts_poses_and_refuses_bad_input_in_one_line(tmp_path):
    poses = random_poses(np.random.default_rng(5), 30)
    np.save(tmp_path / "poses.npy", poses.astype(np.float32))
    ok = subprocess.run([sys.executable, "-m", "realtime.bvh", str(tmp_path / "poses.npy"),
                         "--out", str(tmp_path / "dance.bvh"), "--verify"], cwd=REPO, capture_output=True, text=True)
    assert ok.returncode == 0, ok.stderr
    assert "30 frames (1.20 s at 25 fps)" in ok.stdout
    worst = float(ok.stdout.split("largest joint error ")[1].split()[0])
    assert 0.0 <= worst < 0.1
    positions, _ = read_positions(tmp_path / "dance.bvh")
    assert np.linalg.norm(positions - poses * 100, axis=-1).max() < 0.1

    np.save(tmp_path / "scaled.npy", poses * 1.1)  # another skeleton's lengths
    np.save(tmp_path / "flat.npy", poses.reshape(30, -1))
    (tmp_path / "text.npy").write_text("not numpy")
    for name, words in [("scaled.npy", "link lengths differ"), ("flat.npy", "expected poses"),
                        ("text.npy", "error"), ("missing.npy", "No such file")]:
        bad = subprocess.run([sys.executable, "-m", "realtime.bvh", str(tmp_path / name),
                              "--out", str(tmp_path / "bad.bvh")], cwd=REPO, capture_output=True, text=True)
        assert bad.returncode == 2, name
        assert bad.stderr.count("\n") == 1 and words in bad.stderr, bad.stderr


def test_a_file_is_readable_while_the_show_runs_and_a_bad_pose_repeats_the_last(tmp_path):
    poses = random_poses(np.random.default_rng(7), 60)
    writer = BvhWriter(tmp_path / "live.bvh", BvhRig(LENGTHS), fps=25)
    for pose in poses[:50]:
        writer.process(pose)
    positions, _ = read_positions(tmp_path / "live.bvh")  # not closed: the count written at 25 and 50
    assert len(positions) == 50
    broken = poses[50].copy()
    broken[4] = np.nan
    writer.process(broken)
    writer.close()
    positions, _ = read_positions(tmp_path / "live.bvh")
    assert len(positions) == 51 and writer.held == 1
    assert np.linalg.norm(positions[50] - poses[49] * 100, axis=-1).max() < 0.1


def test_reset_starts_the_motion_over(tmp_path):
    poses = random_poses(np.random.default_rng(9), 10)
    writer = BvhWriter(tmp_path / "again.bvh", BvhRig(LENGTHS), fps=25)
    for pose in poses:
        writer.process(pose)
    writer.reset()
    writer.process(poses[3])
    writer.close()
    positions, _ = read_positions(tmp_path / "again.bvh")
    assert len(positions) == 1
    assert np.linalg.norm(positions[0] - poses[3] * 100, axis=-1).max() < 0.1


def test_the_hierarchy_is_skeleton_json_with_fixed_lengths():
    rig = BvhRig(LENGTHS)
    names = [node.name for node in rig.nodes]
    assert set(JOINT_NAMES) <= set(names) and names[0] == "pelvis"
    extra = sorted(set(names) - set(JOINT_NAMES))
    assert extra == sorted(["pelvis_to_L_hip", "pelvis_to_R_hip", "spine_to_L_shoulder",
                            "spine_to_R_shoulder", "L_ankle_to_L_toe", "R_ankle_to_R_toe"])
    for joint in range(1, N_JOINTS):
        node = rig.nodes[rig.joint_node[joint]]
        assert np.linalg.norm(node.offset) == pytest.approx(LENGTHS[joint - 1] * 100)
        holder = rig.nodes[node.parent]
        assert holder.name in (JOINT_NAMES[PARENTS[joint]], f"{JOINT_NAMES[PARENTS[joint]]}_to_{JOINT_NAMES[joint]}")
    with pytest.raises(ValueError, match="positive link lengths"):
        BvhRig(LENGTHS[:-1])


def blender_command(script: str) -> list[str] | None:
    """How to run a script in Blender here: $CHOREO_BLENDER (a blender binary, or a Python with
    the bpy module), `blender` on PATH, or this Python if it has bpy; None where there is none."""
    exe = os.environ.get("CHOREO_BLENDER") or shutil.which("blender")
    if exe is None:
        return [sys.executable, script] if importlib.util.find_spec("bpy") else None
    if Path(exe).name.startswith("python"):
        return [exe, script]
    return [exe, "--background", "--factory-startup", "--python", script, "--"]


def test_blender_imports_the_file_with_the_documented_recipe(tmp_path):
    """docs/stage-sync.md's recipe (tools/blender_import_bvh.py): Blender's own BVH importer and
    its evaluation of the armature put every joint within 1 cm of the poses, at 25 fps."""
    command = blender_command(str(REPO / "tools" / "blender_import_bvh.py"))
    if command is None:
        pytest.skip("no Blender here (set CHOREO_BLENDER to a blender binary or to a Python with "
                    "bpy, e.g. a separate venv with `pip install bpy`)")
    poses = random_poses(np.random.default_rng(11), 50)
    np.save(tmp_path / "poses.npy", poses.astype(np.float32))
    subprocess.run([sys.executable, "-m", "realtime.bvh", str(tmp_path / "poses.npy"), "--out",
                    str(tmp_path / "dance.bvh")], cwd=REPO, check=True, capture_output=True)
    done = subprocess.run([*command, str(tmp_path / "dance.bvh"), "--check", str(tmp_path / "poses.npy")],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    result = json.loads(done.stdout.strip().splitlines()[-1])
    assert result["fps"] == 25 and result["poses"] == 50 and result["scene_frames"] >= 50
    assert result["max_error_cm"] < 1.0
    assert result["max_travel_cm"] > 100  # the random poses fling the root metres about
