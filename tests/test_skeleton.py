"""The one skeleton table (read by the OSC feed, the renderer and the pose code) equals the data
set's skeleton.json and the skeleton the shipped model was trained on."""

from __future__ import annotations

import json

import pytest
from conftest import shared_path

from realtime.dance import DEFAULT_MODEL
from realtime.pose import Skeleton
from realtime.skeleton import BONES, JOINT_NAMES, PARENTS


def test_canonical_table_matches_skeleton_json() -> None:
    data = json.loads(shared_path("data", "tang2018", "skeleton.json").read_text())
    assert list(JOINT_NAMES) == data["joint_names"]
    assert list(PARENTS) == data["parents"]
    assert [list(bone) for bone in BONES] == data["bones"]


def test_shipped_model_was_trained_on_the_canonical_skeleton() -> None:
    meta_path = DEFAULT_MODEL.with_suffix(".json")
    if not meta_path.is_file():
        pytest.skip(f"no shipped model metadata at {meta_path}")
    shipped = Skeleton.from_dict(json.loads(meta_path.read_text())["skeleton"])
    assert shipped == Skeleton(lengths=shipped.lengths)
