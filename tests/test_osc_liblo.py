"""The OSC feed and control port against liblo's oscdump/oscsend (a peer we did not write)."""
from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest

from osc_support import OSCSEND, OscDump, motion_files, needs_liblo
from realtime.osc.codec import ntp_timetag
from realtime.osc.control import ControlCommand, ControlListener
from realtime.osc.schema import JOINT_NAMES, N_JOINTS, STYLES, BeatEvent, FeedFrame, bone_quaternions, make_schema
from realtime.osc.sender import OscFeed

pytestmark = needs_liblo
# oscdump prints floats with %f: 6 decimals (±5e-7), on top of float32 rounding of metres (< 5e-7 below 8 m).
PRINT_TOLERANCE = 1.5e-6


def synthetic_poses(count: int) -> np.ndarray:
    rng = np.random.default_rng(7)
    return rng.uniform(-3.0, 3.0, size=(count, N_JOINTS, 3)).astype(np.float32)


def real_poses(count: int) -> np.ndarray:
    files = motion_files()
    if not files:
        pytest.skip("no ../shared/data/tang2018/motion/*.npy (set CHOREO_SHARED to the shared folder)")
    poses = np.load(files[0])
    return poses[:: max(1, len(poses) // count)][:count]


def frames_from(poses: np.ndarray) -> list[FeedFrame]:
    return [FeedFrame(index=100 + i, time=i / 25, pose=pose, phase=(i % 5) / 5, tempo=96.5 + i,
                      style=STYLES[i % 4],
                      beat=BeatEvent(i, 96.5 + i, 0.75, i // 3 % 3 + 1, 3) if i % 3 == 0 else None)
            for i, pose in enumerate(poses)]


def floats(fields: list[str]) -> np.ndarray:
    return np.array([float(v) for v in fields], dtype=np.float64)


def group_by_frame(lines: list[list[str]], prefix: str) -> dict[int, list[list[str]]]:
    """Messages keyed by frame index: each bundle opens with PREFIX/frame."""
    frames: dict[int, list[list[str]]] = {}
    current = None
    for fields in lines:
        if fields[1] == f"{prefix}/frame":
            current = int(fields[3])
            frames.setdefault(current, []).append(fields)
        elif fields[1] != "/osc_test/done":
            assert current is not None, f"message before any {prefix}/frame: {fields}"
            frames[current].append(fields)
    return frames


def decode_dumped_frame(messages: list[list[str]], schema: str, prefix: str) -> dict:
    pose = np.full((N_JOINTS, 3), np.nan)
    quats = np.full((N_JOINTS - 1, 4), np.nan)
    out: dict = {"timetags": {m[0] for m in messages}, "beat": None, "bar": None}
    for fields in messages:
        address, types, args = fields[1], fields[2], fields[3:]
        if address == f"{prefix}/frame":
            assert types == "if"
            out["time"] = float(args[1])
        elif address == f"{prefix}/pose":
            assert types == "f" * 63
            pose = floats(args).reshape(N_JOINTS, 3)
        elif address.startswith(f"{prefix}/joint/"):
            assert types == "fff"
            pose[JOINT_NAMES.index(address.rsplit("/", 1)[1])] = floats(args)
        elif address == "/joint":
            assert types == "sifff" and args[1] == "1"
            pose[JOINT_NAMES.index(args[0])] = floats(args[2:])
        elif address == f"{prefix}/orient":
            assert types == "f" * 80
            quats = floats(args).reshape(-1, 4)
        elif address.startswith(f"{prefix}/orient/"):
            assert types == "ffff"
            quats[JOINT_NAMES.index(address.rsplit("/", 1)[1]) - 1] = floats(args)
        elif address == f"{prefix}/beat":
            assert types == "iff"
            out["beat"] = (int(args[0]), float(args[1]), float(args[2]))
        elif address == f"{prefix}/bar":
            assert types == "ii"
            out["bar"] = (int(args[0]), int(args[1]))
        elif address == f"{prefix}/phase":
            out["phase"] = float(args[0])
        elif address == f"{prefix}/tempo":
            out["tempo"] = float(args[0])
        elif address == f"{prefix}/style":
            assert types == "s"
            out["style"] = args[0]
        elif address == f"{prefix}/style/weights":
            out["weights"] = floats(args)
        else:
            raise AssertionError(f"unexpected address {address} in schema {schema}")
    out["pose"], out["quats"] = pose, quats
    return out


def timetag_text(tag: int) -> str:
    return f"{tag >> 32:08x}.{tag & 0xFFFFFFFF:08x}"


@pytest.mark.parametrize("source", ["synthetic", "tang2018"])
@pytest.mark.parametrize("schema_name", ["flat", "joints", "osceleton"])
@pytest.mark.parametrize("orientations", [False, True])
def test_oscdump_receives_the_poses_sent(schema_name: str, orientations: bool, source: str) -> None:
    poses = synthetic_poses(12) if source == "synthetic" else real_poses(12)
    prefix = "/stage/dancer1"
    frames = frames_from(poses)
    dump = OscDump()
    try:
        feed = OscFeed([f"127.0.0.1:{dump.port}"], make_schema(schema_name, prefix, orientations))
        start = time.time() - 60  # past timetags: liblo holds bundles stamped in the future until then
        for k, frame in enumerate(frames):
            feed.process(frame, unix_time=start + k / 25)
            time.sleep(0.002)  # well under oscdump's socket buffer
        dump.send_marker()
        lines = dump.read_until("/osc_test/done")
        feed.close()
    finally:
        dump.close()
    assert all(stats.errors == 0 for stats in feed.stats)
    received = group_by_frame(lines, prefix)
    assert sorted(received) == [frame.index for frame in frames]
    for k, frame in enumerate(frames):
        got = decode_dumped_frame(received[frame.index], schema_name, prefix)
        assert got["timetags"] == {timetag_text(ntp_timetag(start + k / 25))}
        np.testing.assert_allclose(got["pose"], frame.pose, rtol=0, atol=PRINT_TOLERANCE)
        assert got["time"] == pytest.approx(frame.time, abs=1e-6)
        assert got["phase"] == pytest.approx(frame.phase, abs=1e-6)
        assert got["tempo"] == pytest.approx(frame.tempo, abs=1e-4)
        assert got["style"] == frame.style
        np.testing.assert_array_equal(got["weights"], [float(s == frame.style) for s in STYLES])
        if frame.beat is None:
            assert got["beat"] is None and got["bar"] is None
        else:
            assert got["beat"][0] == frame.beat.index
            assert got["bar"] == (frame.beat.bar_position, frame.beat.meter)
            assert got["beat"][1:] == pytest.approx((frame.beat.bpm, frame.beat.confidence), abs=1e-4)
        if orientations:
            np.testing.assert_allclose(got["quats"], bone_quaternions(frame.pose), atol=PRINT_TOLERANCE)
        else:
            assert np.isnan(got["quats"]).all()


def test_replay_cli_streams_a_pose_file_to_oscdump(tmp_path) -> None:
    poses = synthetic_poses(10)
    path = tmp_path / "poses.npy"
    np.save(path, poses)
    dump = OscDump()
    try:
        result = subprocess.run([sys.executable, "-m", "realtime.osc", str(path), "--to", f"127.0.0.1:{dump.port}",
                                 "--schema", "osceleton", "--fps", "50", "--bpm", "1000"],
                                capture_output=True, text=True, timeout=30)
        dump.send_marker()
        lines = dump.read_until("/osc_test/done")
    finally:
        dump.close()
    assert result.returncode == 0, result.stderr
    received = group_by_frame(lines, "/choreo")
    assert sorted(received) == list(range(10))
    beats = []
    for index, messages in received.items():
        got = decode_dumped_frame(messages, "osceleton", "/choreo")
        np.testing.assert_allclose(got["pose"], poses[index], atol=PRINT_TOLERANCE)
        if got["beat"] is not None:
            beats.append(index)
    assert beats == [0, 3, 6, 9]  # 1000 BPM at 50 fps: a beat every 3 frames


# (oscsend arguments, the command it must produce or None when it must be refused)
OSCSEND_CASES: list[tuple[list[str], ControlCommand | None]] = [
    (["/choreo/style", "s", "Tango"], ControlCommand("style", "tango")),
    (["/choreo/style", "s", "chacha"], ControlCommand("style", "cha-cha")),
    (["/choreo/style", "s", "salsa"], None),
    (["/choreo/style", "i", "2"], None),
    (["/choreo/style/rumba", "f", "0.25"], ControlCommand("style_weight", ("rumba", 0.25))),
    (["/choreo/style/waltz", "i", "1"], ControlCommand("style_weight", ("waltz", 1.0))),
    (["/choreo/style/waltz", "f", "1.5"], None),
    (["/choreo/style/weights", "ffff", "0", "0.5", "0.5", "0"], ControlCommand("style_weights", (0.0, 0.5, 0.5, 0.0))),
    (["/choreo/style/weights", "fff", "0", "0.5", "0.5"], None),
    (["/choreo/style/weights", "ffff", "0", "0", "0", "0"], None),
    (["/choreo/energy", "f", "1.75"], ControlCommand("energy", 1.75)),
    (["/choreo/energy", "d", "0.5"], ControlCommand("energy", 0.5)),
    (["/choreo/energy", "f", "2.5"], None),
    (["/choreo/energy", "f", "-0.1"], None),
    (["/choreo/energy", "s", "high"], None),
    (["/choreo/hold", "T"], ControlCommand("hold", True)),
    (["/choreo/hold", "i", "0"], ControlCommand("hold", False)),
    (["/choreo/hold", "f", "1"], ControlCommand("hold", True)),
    (["/choreo/hold", "i", "7"], None),
    (["/choreo/reset"], ControlCommand("reset")),
    (["/choreo/reset", "i", "1"], ControlCommand("reset")),
    (["/choreo/seed", "i", "1234"], ControlCommand("seed", 1234)),
    (["/choreo/seed", "f", "3.5"], None),
    (["/choreo/seed", "i", "-1"], None),
    (["/choreo/tempo", "f", "120"], None),
    (["/other/energy", "f", "1"], None),
]


def test_oscsend_drives_the_control_listener() -> None:
    with ControlListener(port=0) as listener:
        port = str(listener.address[1])
        for args, _ in OSCSEND_CASES:
            subprocess.run([OSCSEND, "127.0.0.1", port, *args], check=True, timeout=10)
        time.sleep(0.05)
        commands = listener.poll()
        expected = [command for _, command in OSCSEND_CASES if command is not None]
        assert commands == expected
        stats = listener.stats
        assert stats.datagrams == len(OSCSEND_CASES)
        assert stats.accepted == len(expected)
        assert stats.invalid + stats.unknown == len(OSCSEND_CASES) - len(expected)
        assert stats.unknown == 2 and stats.malformed == 0
