"""OscFeed against python-osc's server, unreachable and absent peers, target parsing, the CLI."""
from __future__ import annotations

import signal
import socket
import struct
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from pythonosc.dispatcher import Dispatcher
from pythonosc.osc_server import ThreadingOSCUDPServer

from osc_support import free_udp_port
from realtime.osc.schema import JOINT_NAMES, N_JOINTS, STYLES, BeatEvent, FeedFrame
from realtime.osc.sender import OscFeed, parse_target


def make_frames(count: int) -> list[FeedFrame]:
    rng = np.random.default_rng(3)
    poses = rng.normal(0.0, 1.0, size=(count, N_JOINTS, 3)).astype(np.float32)
    return [FeedFrame(index=i, time=i * 0.04, pose=poses[i], phase=0.1 * i, tempo=128.0, style=STYLES[1],
                      beat=BeatEvent(i, 128.0, 0.5, 2, 4) if i == 2 else None) for i in range(count)]


class PythonOscReceiver:
    """A python-osc ThreadingOSCUDPServer on loopback collecting (address, args, timetag)."""

    def __init__(self) -> None:
        self.messages: list[tuple[str, tuple]] = []
        dispatcher = Dispatcher()
        dispatcher.set_default_handler(lambda address, *args: self.messages.append((address, args)))
        self.server = ThreadingOSCUDPServer(("127.0.0.1", 0), dispatcher)
        self.port = self.server.server_address[1]
        self.thread = threading.Thread(target=self.server.serve_forever, kwargs={"poll_interval": 0.02}, daemon=True)
        self.thread.start()

    def wait_for(self, count: int, timeout: float = 5.0) -> None:
        deadline = time.monotonic() + timeout
        while len(self.messages) < count and time.monotonic() < deadline:
            time.sleep(0.01)

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()


@pytest.mark.parametrize("schema", ["flat", "joints", "osceleton"])
def test_python_osc_server_round_trip_to_two_targets(schema: str) -> None:
    receivers = [PythonOscReceiver(), PythonOscReceiver()]
    frames = make_frames(5)
    try:
        with OscFeed([f"127.0.0.1:{r.port}" for r in receivers], schema) as feed:
            for frame in frames:
                feed.process(frame, unix_time=time.time() - 1)
        bundles = [feed.schema.encode(frame, 1) for frame in frames]
        # frame, pose message(s), phase, tempo, style, weights; + the beat and bar; + P/frame again per extra bundle
        per_frame = {"flat": 6, "joints": 26, "osceleton": 26}[schema]
        expected = len(frames) * per_frame + 2 + sum(len(b) - 1 for b in bundles)
        for receiver in receivers:
            receiver.wait_for(expected)
            assert len(receiver.messages) == expected
            poses = {}
            current = None
            for address, args in receiver.messages:
                if address == "/choreo/frame":
                    current = args[0]
                    poses.setdefault(current, np.full((N_JOINTS, 3), np.nan, dtype=np.float32))
                elif address == "/choreo/pose":
                    poses[current] = np.asarray(args, dtype=np.float32).reshape(N_JOINTS, 3)
                elif address.startswith("/choreo/joint/"):
                    poses[current][JOINT_NAMES.index(address.rsplit("/", 1)[1])] = args
                elif address == "/joint":
                    assert args[1] == 1
                    poses[current][JOINT_NAMES.index(args[0])] = args[2:]
                elif address == "/choreo/beat":
                    assert current == 2 and args[0] == 2 and args[1] == 128.0 and args[2] == 0.5
                elif address == "/choreo/bar":
                    assert current == 2 and args == (2, 4)
                elif address == "/choreo/style":
                    assert args == ("rumba",)
            for frame in frames:
                np.testing.assert_array_equal(poses[frame.index], frame.pose)  # float32 is exact on the wire
    finally:
        for receiver in receivers:
            receiver.close()
    assert [s.errors for s in feed.stats] == [0, 0]
    assert all(s.packets == sum(len(b) for b in bundles) for s in feed.stats)


def test_unreachable_port_is_counted_not_raised() -> None:
    port = free_udp_port()  # nobody listens: loopback answers ICMP port unreachable
    listening = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    listening.bind(("127.0.0.1", 0))
    try:
        sent = 0
        with OscFeed([f"127.0.0.1:{port}", listening.getsockname()]) as feed:
            # until two refusals are counted (the kernel can hold back an ICMP error for a while:
            # a clean-clone CI run once saw none in the first 6 sends), at most 1 s of frames
            for frame in make_frames(200):
                feed.process(frame)
                sent += 1
                time.sleep(0.005)  # let the ICMP error come back before the next send
                if feed.stats[0].refused >= 2 and sent >= 6:
                    break
            dead, alive = feed.stats
        assert dead.refused >= 2 and dead.errors == dead.refused
        assert dead.packets + dead.refused == sent  # each refused send is one frame lost, nothing raised
        assert "refused" in dead.last_error.lower()
        assert alive.errors == 0 and alive.packets == sent
        assert sum(len(listening.recv(2048)) for _ in range(sent)) == alive.bytes
    finally:
        listening.close()


def test_absent_host_never_blocks_or_raises() -> None:
    # 192.0.2.0/24 is TEST-NET-1: routable-looking, never answers. Sends must return at once.
    with OscFeed(["192.0.2.1:9000"]) as feed:
        start = time.perf_counter()
        for frame in make_frames(20):
            feed.process(frame)
        elapsed = time.perf_counter() - start
        stats = feed.stats[0]
    assert stats.packets + stats.errors == 20
    assert elapsed < 1.0


@pytest.mark.parametrize("text, message", [
    ("localhost", "must be HOST:PORT"),
    (":9000", "must be HOST:PORT"),
    ("host:", "must be HOST:PORT"),
    ("host:port", "port must be a number"),
    ("host:70000", "port must be a number"),
    ("::1:9000", "IPv6 addresses in brackets"),
])
def test_bad_targets_give_a_readable_error(text: str, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        parse_target(text)


def test_target_parsing_accepts_names_and_ipv6() -> None:
    assert parse_target("127.0.0.1:9000") == ("127.0.0.1", 9000)
    assert parse_target("stage-pc.local:57120") == ("stage-pc.local", 57120)
    assert parse_target("[::1]:7000") == ("::1", 7000)
    with pytest.raises(ValueError, match="cannot resolve"):
        OscFeed(["no-such-host.invalid:9000"])


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "realtime.osc", *args], capture_output=True, text=True, timeout=30)


def test_cli_bad_input_is_one_clear_line(tmp_path) -> None:
    wrong_shape = tmp_path / "wrong.npy"
    np.save(wrong_shape, np.zeros((4, 20, 3), dtype=np.float32))
    not_finite = tmp_path / "nan.npy"
    np.save(not_finite, np.full((2, N_JOINTS, 3), np.nan, dtype=np.float32))
    good = tmp_path / "good.npy"
    np.save(good, np.zeros((2, N_JOINTS, 3), dtype=np.float32))
    cases = [
        ((str(tmp_path / "missing.npy"), "--to", "127.0.0.1:9000"), "pose file not found"),
        ((str(wrong_shape), "--to", "127.0.0.1:9000"), "expected poses of shape [frames, 21, 3], got [4, 20, 3]"),
        ((str(not_finite), "--to", "127.0.0.1:9000"), "must be finite"),
        ((str(good), "--to", "127.0.0.1"), "must be HOST:PORT"),
        ((str(good), "--to", "127.0.0.1:9000", "--fps", "0"), "--fps must be"),
    ]
    for args, message in cases:
        result = run_cli(*args)
        assert result.returncode != 0, args
        lines = result.stderr.strip().splitlines()
        assert len(lines) == 1 and message in lines[0], result.stderr


def test_a_peer_that_starts_later_receives_from_then_on() -> None:
    port = free_udp_port()
    with OscFeed([f"127.0.0.1:{port}"]) as feed:
        frames = make_frames(6)
        for frame in frames[:3]:
            feed.process(frame)
            time.sleep(0.005)
        assert feed.stats[0].refused >= 1
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as late:  # e.g. TouchDesigner restarted
            late.bind(("127.0.0.1", port))
            late.settimeout(2)
            # an ICMP error still pending from before may cost the first frame, never more
            delivered = [feed.process(frame) for frame in frames[3:]]
            assert delivered[1:] == [1, 1]
            assert all(late.recv(2048).startswith(b"#bundle\x00") for _ in range(sum(delivered)))


def test_cli_loop_runs_until_interrupted_and_reports_counters(tmp_path) -> None:
    path = tmp_path / "poses.npy"
    np.save(path, np.zeros((3, N_JOINTS, 3), dtype=np.float32))
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as peer:
        peer.bind(("127.0.0.1", 0))
        peer.settimeout(10)
        process = subprocess.Popen([sys.executable, "-m", "realtime.osc", str(path), "--loop", "--fps", "100",
                                    "--to", "127.0.0.1:%d" % peer.getsockname()[1]],
                                   stderr=subprocess.PIPE, text=True)
        indices = []
        while len(indices) < 8:  # more frames than the file holds: it looped
            indices.append(struct.unpack(">i", peer.recv(2048)[40:44])[0])
        process.send_signal(signal.SIGINT)
        _, stderr = process.communicate(timeout=10)
    assert indices == list(range(indices[0], indices[0] + 8))
    assert process.returncode == 0
    assert "frames" in stderr and "0 errors" in stderr
