"""Imports a Choreo BVH into Blender with the settings its units and axes need; checks it if asked.

    blender --background --python tools/blender_import_bvh.py -- dance.bvh [--save dance.blend] [--check poses.npy]

(or `python tools/blender_import_bvh.py dance.bvh ...` with a Python that has the `bpy` module.)
Choreo's BVH is in centimetres, y up, the dancer facing +z; Blender works in metres, z up. The
import scales by 0.01 and takes the file's up as `Y` and its forward as `-Z` (so the dancer stands
on Blender's floor), sets the scene to the file's 25 fps and length, and starts at frame 1.

`--check POSES.npy` compares, at every frame, the armature's bone heads in world space (Blender's
own evaluation of the imported animation) with the poses the file was written from (metres, y up,
mapped to Blender's axes: x, -z, y) and prints one JSON line: frames, scene fps, largest error in cm.
It runs inside Blender (its bundled numpy), not in Choreo's environment.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import bpy
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repo: its one joint table
from realtime.skeleton import JOINT_NAMES  # noqa: E402 - after the path that finds it


def import_bvh(path: str):
    """The imported armature object, with the scene's frame rate and range set from the file."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.import_anim.bvh(filepath=path, global_scale=0.01, axis_forward="-Z", axis_up="Y",
                            frame_start=1, rotate_mode="NATIVE", use_fps_scale=False,
                            update_scene_fps=True, update_scene_duration=True)
    return next(obj for obj in bpy.context.scene.objects if obj.type == "ARMATURE")


def check(armature, poses_path: str) -> dict:
    """Largest distance (cm) between a bone head and its joint in the poses, over every frame."""
    poses = np.load(poses_path).astype(np.float64)
    expected = np.stack([poses[..., 0], -poses[..., 2], poses[..., 1]], axis=-1)  # y up -> z up
    scene = bpy.context.scene
    frames = scene.frame_end - scene.frame_start + 1
    heads = []
    for k in range(min(frames, len(poses))):
        scene.frame_set(scene.frame_start + k)
        world = armature.matrix_world
        heads.append([list(world @ armature.pose.bones[name].head) for name in JOINT_NAMES])
    heads = np.array(heads)
    error_cm = np.linalg.norm(heads - expected[:len(heads)], axis=-1) * 100
    return {"scene_frames": frames, "poses": len(poses), "fps": scene.render.fps / scene.render.fps_base,
            "max_error_cm": round(float(error_cm.max()), 4),
            # the armature moves (a still one matches still poses too), and stands on the floor
            "max_travel_cm": round(float(np.ptp(heads, axis=0).max()) * 100, 1),
            "lowest_z_m": round(float(heads[..., 2].min()), 3)}


def main() -> int:
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    parser = argparse.ArgumentParser(prog="blender_import_bvh", description=__doc__.split("\n")[0])
    parser.add_argument("bvh")
    parser.add_argument("--save", help="write the scene to this .blend")
    parser.add_argument("--check", metavar="POSES.npy", help="compare the armature with these poses")
    args = parser.parse_args(argv)
    armature = import_bvh(args.bvh)
    if args.check:
        print(json.dumps(check(armature, args.check)))
    if args.save:
        bpy.ops.wm.save_as_mainfile(filepath=args.save)
    return 0


if __name__ == "__main__":
    sys.exit(main())
