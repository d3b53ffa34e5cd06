"""Pose representation: exact bone lengths by construction, FK round trip, torch FK == numpy FK."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import shared_path

from realtime.pose import (FEATURES, RootIntegrator, body_positions, decode, encode, heading,
                           link_vectors, load_skeleton, mean_link_lengths)


@pytest.fixture(scope="module")
def real():
    skeleton = load_skeleton(shared_path("data", "tang2018", "skeleton.json"))
    motion = np.load(shared_path("data", "tang2018", "motion", "R_2.npy"))[:400]
    return skeleton.with_lengths(mean_link_lengths([motion], skeleton)), motion


def test_round_trip_is_exact_on_a_fixed_skeleton(real):
    skeleton, motion = real
    # real marker data has varying link lengths; its FK image is the same dance on fixed bones
    fixed = decode(encode(motion, skeleton), skeleton, motion[0, 0, [0, 2]], heading(motion[0], skeleton))
    again = decode(encode(fixed, skeleton), skeleton, fixed[0, 0, [0, 2]], heading(fixed[0], skeleton))
    assert np.abs(again - fixed).max() < 1e-4
    lengths = np.linalg.norm(link_vectors(fixed, skeleton), axis=-1)
    assert np.abs(lengths - np.asarray(skeleton.lengths)).max() < 1e-4
    # and it stays close to the markers: only the bone-length noise (a few cm) differs
    assert np.abs(fixed - motion).mean() < 0.03
    assert fixed.shape == motion.shape and fixed.dtype == np.float32


def test_root_travel_and_turn_are_recovered(real):
    skeleton, motion = real
    fixed = decode(encode(motion, skeleton), skeleton, motion[0, 0, [0, 2]], heading(motion[0], skeleton))
    travel_true = motion[-1, 0, [0, 2]] - motion[0, 0, [0, 2]]
    travel = fixed[-1, 0, [0, 2]] - fixed[0, 0, [0, 2]]
    assert np.linalg.norm(travel_true) > 0.2  # the dance does travel
    assert np.abs(travel - travel_true).max() < 1e-3


def test_streaming_fk_equals_whole_sequence(real):
    skeleton, motion = real
    features = encode(motion[:50], skeleton)
    integrator = RootIntegrator(skeleton)
    streamed = np.stack([integrator.process(f) for f in features])
    assert np.array_equal(streamed, decode(features, skeleton))
    assert features.shape == (50, FEATURES)


def test_torch_and_numpy_fk_agree(real):
    torch = pytest.importorskip("torch", reason="PyTorch is not installed: it comes with the train extra (make train or make test)")
    skeleton, motion = real
    features = encode(motion[:20], skeleton)
    lengths = np.asarray(skeleton.lengths, np.float32)
    ancestry = skeleton.ancestry()
    ours = body_positions(features, lengths, ancestry)
    theirs = body_positions(torch.from_numpy(features), torch.from_numpy(lengths),
                            torch.from_numpy(ancestry)).numpy()
    assert np.abs(ours - theirs).max() < 1e-6
    assert np.abs(ours[:, 0]).max() == 0.0  # the pelvis is the body-frame origin
