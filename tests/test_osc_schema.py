"""The address table, packet sizes, wire format (checked with python-osc's parser) and quaternions."""
from __future__ import annotations

import numpy as np
import pytest
from pythonosc.osc_bundle import OscBundle
from pythonosc.osc_message import OscMessage
from pythonosc.osc_message_builder import OscMessageBuilder

from osc_support import motion_files
from realtime.osc.codec import (NTP_UNIX_OFFSET, OscDecodeError, decode_packet, encode_message, ntp_timetag,
                                pack_bundles, unix_time)
from realtime.osc.schema import (BONE_JOINTS, JOINT_NAMES, MAX_PACKET_BYTES, N_JOINTS, PARENTS, REST_DIRECTIONS,
                                 SCHEMAS, STYLES, BeatEvent, FeedFrame, bone_quaternions, make_schema, rotate)


def flatten(packet: bytes) -> list[OscMessage]:
    """python-osc's own parser (not ours) over a packet."""
    bundle = OscBundle(packet)
    messages = []
    for content in bundle:
        assert isinstance(content, OscMessage), "feed bundles are flat"
        messages.append(content)
    return messages


@pytest.mark.parametrize("schema_name", sorted(SCHEMAS))
@pytest.mark.parametrize("orientations", [False, True])
@pytest.mark.parametrize("prefix", ["/choreo", "/a/rather/long/prefix/for/dancer/number/seven"])
@pytest.mark.parametrize("with_beat", [False, True])
def test_every_packet_fits_and_parses(schema_name: str, orientations: bool, prefix: str, with_beat: bool) -> None:
    schema = make_schema(schema_name, prefix, orientations)
    pose = np.random.default_rng(1).normal(size=(N_JOINTS, 3)).astype(np.float32)
    frame = FeedFrame(index=2**31 - 1, time=12345.678, pose=pose, phase=0.25, tempo=174.0, style="waltz",
                      beat=BeatEvent(99, 174.0, 1.0, 3, 3) if with_beat else None)
    timetag = ntp_timetag(1_800_000_000.5)
    packets = schema.encode(frame, timetag)
    assert all(len(packet) <= MAX_PACKET_BYTES for packet in packets), [len(p) for p in packets]
    messages: list[OscMessage] = []
    for packet in packets:
        bundle = OscBundle(packet)
        assert bundle.timestamp == pytest.approx(1_800_000_000.5, abs=1e-6)
        contents = flatten(packet)
        assert contents[0].address == f"{prefix}/frame"
        assert contents[0].params == [2**31 - 1, pytest.approx(12345.678, abs=1e-3)]
        messages.extend(contents[1:])
    addresses = [m.address for m in messages]
    assert len(addresses) == len(set(addresses)) or schema_name == "osceleton"
    per_frame_messages = 1 if schema_name == "flat" else N_JOINTS  # pose
    per_frame_messages += 4 + 2 * with_beat  # phase, tempo, style, weights (+ beat, bar)
    if orientations:
        per_frame_messages += 1 if schema_name == "flat" else len(BONE_JOINTS)
    assert len(messages) == per_frame_messages
    by_address = {m.address: m.params for m in messages}
    assert by_address[f"{prefix}/style"] == ["waltz"]
    assert by_address[f"{prefix}/style/weights"] == [0.0, 0.0, 0.0, 1.0]
    if with_beat:
        assert by_address[f"{prefix}/beat"] == [99, 174.0, 1.0]
        assert by_address[f"{prefix}/bar"] == [3, 3]  # the third beat of a 3/4 bar
    else:
        assert f"{prefix}/bar" not in by_address
    if schema_name == "flat":
        np.testing.assert_array_equal(np.float32(by_address[f"{prefix}/pose"]), pose.reshape(-1))
    if orientations and schema_name == "flat":
        np.testing.assert_array_equal(np.float32(by_address[f"{prefix}/orient"]), bone_quaternions(pose).reshape(-1))


def test_a_beat_without_a_known_bar_sends_no_bar_message() -> None:
    frame = FeedFrame(index=1, time=0.04, pose=np.zeros((N_JOINTS, 3), np.float32), beat=BeatEvent(5, 120.0, 0.9))
    addresses = [m.address for packet in make_schema("flat").encode(frame, 1) for m in flatten(packet)]
    assert "/choreo/beat" in addresses and "/choreo/bar" not in addresses


def test_own_encoder_matches_python_osc_bytes_and_decoder_reads_them() -> None:
    builder = OscMessageBuilder("/choreo/beat")
    for value in (7, 121.5, "tango"):
        builder.add_arg(value)
    reference = builder.build().dgram
    ours = encode_message("/choreo/beat", "ifs", (7, 121.5, "tango"))
    assert ours == reference
    decoded = decode_packet(reference)[0]
    assert (decoded.address, decoded.type_tags, decoded.args) == ("/choreo/beat", "ifs", (7, 121.5, "tango"))


def test_timetag_is_ntp_fixed_point() -> None:
    assert ntp_timetag(0.0) == NTP_UNIX_OFFSET << 32
    assert ntp_timetag(1.5) == ((NTP_UNIX_OFFSET + 1) << 32) | (1 << 31)
    assert unix_time(ntp_timetag(1_765_000_000.123456)) == pytest.approx(1_765_000_000.123456, abs=1e-6)


def test_pack_bundles_splits_in_order_and_refuses_an_oversized_message() -> None:
    lead = encode_message("/f", "i", (1,))
    elements = [encode_message(f"/m{k}", "f" * 20, [k] * 20) for k in range(12)]
    packets = pack_bundles(5, elements, 400, lead=lead)
    assert len(packets) > 1 and all(len(p) <= 400 for p in packets)
    decoded = [m.address for p in packets for m in decode_packet(p)]
    assert [a for a in decoded if a != "/f"] == [f"/m{k}" for k in range(12)]
    assert decoded.count("/f") == len(packets)
    with pytest.raises(ValueError, match="cannot fit"):
        pack_bundles(5, [encode_message("/big", "f" * 400, [0.0] * 400)], 1200)


def test_encode_rejects_a_wrong_pose_or_style() -> None:
    schema = make_schema("flat")
    with pytest.raises(ValueError, match=r"pose must be \[21, 3\]"):
        schema.encode(FeedFrame(0, 0.0, np.zeros((20, 3), np.float32)), 1)
    with pytest.raises(ValueError, match="unknown style"):
        schema.encode(FeedFrame(0, 0.0, np.zeros((21, 3), np.float32), style="salsa"), 1)
    with pytest.raises(ValueError, match="unknown OSC schema"):
        make_schema("bvh")
    with pytest.raises(ValueError, match="prefix"):
        make_schema("flat", prefix="choreo")


def rest_pose() -> np.ndarray:
    """Joints placed by walking the rest directions from the pelvis (bone length 0.3 m)."""
    pose = np.zeros((N_JOINTS, 3))
    for joint in BONE_JOINTS:
        pose[joint] = pose[PARENTS[joint]] + 0.3 * np.array(REST_DIRECTIONS[JOINT_NAMES[joint]])
    return pose


def bone_directions(pose: np.ndarray) -> np.ndarray:
    bones = np.array([pose[j] - pose[PARENTS[j]] for j in BONE_JOINTS], dtype=np.float64)
    return bones / np.linalg.norm(bones, axis=1, keepdims=True)


def check_quaternions_reproduce_bones(poses: np.ndarray) -> None:
    rest = np.array([REST_DIRECTIONS[JOINT_NAMES[j]] for j in BONE_JOINTS], dtype=np.float64)
    for pose in poses:
        quats = bone_quaternions(pose).astype(np.float64)
        np.testing.assert_allclose(np.linalg.norm(quats, axis=1), 1.0, atol=1e-6)
        np.testing.assert_allclose(rotate(quats, rest), bone_directions(pose), atol=1e-5)


def test_quaternions_rotate_rest_directions_onto_synthetic_bones() -> None:
    np.testing.assert_allclose(bone_quaternions(rest_pose()), np.tile([0, 0, 0, 1], (len(BONE_JOINTS), 1)), atol=1e-7)
    check_quaternions_reproduce_bones(np.random.default_rng(5).normal(size=(50, N_JOINTS, 3)))
    turned = rest_pose()  # a quarter turn about y (dancer faces +x): left arm now points -z
    turned = turned @ np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0]], dtype=np.float64).T
    quats = bone_quaternions(turned)
    upper_arm = BONE_JOINTS.index(JOINT_NAMES.index("L_elbow"))
    np.testing.assert_allclose(quats[upper_arm], [0, np.sqrt(0.5), 0, np.sqrt(0.5)], atol=1e-6)


def test_quaternions_of_degenerate_bones() -> None:
    pose = rest_pose()
    head = JOINT_NAMES.index("head")
    pose[head] = pose[PARENTS[head]] - np.array([0.0, 0.3, 0.0])  # head bone exactly reversed
    hand = JOINT_NAMES.index("L_hand")
    pose[hand] = pose[PARENTS[hand]]  # zero-length bone
    quats = bone_quaternions(pose)
    k_head, k_hand = BONE_JOINTS.index(head), BONE_JOINTS.index(hand)
    np.testing.assert_allclose(rotate(quats[[k_head]].astype(np.float64), np.array([[0.0, 1.0, 0.0]])),
                               [[0.0, -1.0, 0.0]], atol=1e-6)
    np.testing.assert_array_equal(quats[k_hand], [0, 0, 0, 1])
    assert np.isfinite(quats).all()


def test_quaternions_reproduce_real_bones() -> None:
    files = motion_files()
    if not files:
        pytest.skip("no ../shared/data/tang2018/motion/*.npy (set CHOREO_SHARED to the shared folder)")
    for path in files[:: max(1, len(files) // 4)]:
        poses = np.load(path)
        check_quaternions_reproduce_bones(poses[:: max(1, len(poses) // 40)])


def test_decoder_rejects_what_python_osc_would_not_build() -> None:
    good = encode_message("/choreo/energy", "f", (1.0,))
    for bad in (good[:-1], good[:-4], good + b"\x00\x00\x00\x00", b"#bundle\x00" + b"\x00" * 4,
                b"#bundle\x00" + b"\x00" * 8 + (100).to_bytes(4, "big") + good, b"/a\x00\x00,x\x00\x00"):
        with pytest.raises(OscDecodeError):
            decode_packet(bad)
