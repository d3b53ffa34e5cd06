"""OSC feed cost per frame: encode, and encode + send to one loopback target, per schema.

Also times the control listener's per-frame poll, and python-osc's bundle/message builders on the flat schema's messages, the reference the
hand-rolled encoder has to beat. `python -m realtime.osc.bench [--quick]` prints one JSON object.
"""
from __future__ import annotations

import argparse
import json
import socket
import time

import numpy as np

from realtime.osc.codec import encode_message, ntp_timetag
from realtime.osc.control import ControlListener
from realtime.osc.schema import N_JOINTS, SCHEMAS, STYLES, BeatEvent, FeedFrame, make_schema
from realtime.osc.sender import OscFeed


def _frames(count: int) -> list[FeedFrame]:
    rng = np.random.default_rng(0)
    poses = rng.normal(0.0, 0.5, size=(count, N_JOINTS, 3)).astype(np.float32)
    return [FeedFrame(index=i, time=i / 25, pose=poses[i], phase=(i % 12) / 12, tempo=120.0, style=STYLES[i % 4],
                      beat=BeatEvent(i // 12, 120.0, 0.8) if i % 12 == 0 else None) for i in range(count)]


def _summary(durations_s: list[float]) -> dict:
    micros = np.asarray(durations_s) * 1e6
    return {"median_us": round(float(np.median(micros)), 2), "p99_us": round(float(np.percentile(micros, 99)), 2)}


def _time_each(function, frames: list[FeedFrame]) -> list[float]:
    durations = []
    for frame in frames:
        start = time.perf_counter()
        function(frame)
        durations.append(time.perf_counter() - start)
    return durations


def _python_osc_flat(frames: list[FeedFrame]) -> list[float]:
    from pythonosc.osc_bundle_builder import OscBundleBuilder
    from pythonosc.osc_message_builder import OscMessageBuilder

    def build(frame: FeedFrame) -> bytes:
        bundle = OscBundleBuilder(time.time())
        for address, values in (("/choreo/frame", [frame.index, frame.time]),
                                ("/choreo/pose", frame.pose.reshape(-1).tolist()),
                                ("/choreo/phase", [frame.phase]), ("/choreo/tempo", [frame.tempo]),
                                ("/choreo/style", [frame.style]), ("/choreo/style/weights", [1.0, 0.0, 0.0, 0.0])):
            message = OscMessageBuilder(address)
            for value in values:
                message.add_arg(value)
            bundle.add_content(message.build())
        return bundle.build().dgram

    return _time_each(build, frames)


def _control_poll(polls: int) -> dict:
    """ControlListener.poll(): idle (the usual frame), and with a flood waiting (the bounded worst case)."""
    with ControlListener(port=0) as listener, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as flooder:
        idle = _time_each(lambda _: listener.poll(), list(range(polls)))
        energy = encode_message("/choreo/energy", "f", (1.0,))
        flooded = []
        for _ in range(max(10, polls // 20)):
            for _ in range(300):  # more than one poll may read: the kernel buffer holds ~150 of these
                flooder.sendto(energy, listener.address)
            start = time.perf_counter()
            listener.poll()
            flooded.append(time.perf_counter() - start)
            listener.reset()
        return {"idle": _summary(idle), "flooded": _summary(flooded),
                "max_datagrams_per_poll": listener.max_datagrams_per_poll,
                "max_commands_per_poll": listener.max_commands_per_poll}


def run(quick: bool) -> dict:
    """Median / p99 µs per frame for each schema (with and without orientations), and control polling."""
    frames = _frames(300 if quick else 3000)
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))  # a listening peer; unread datagrams are dropped by its kernel buffer
    results: dict = {"frames": len(frames), "unit": "microseconds per frame", "schemas": {}}
    try:
        for name in SCHEMAS:
            for orientations in (False, True):
                schema = make_schema(name, orientations=orientations)
                timetag = ntp_timetag(time.time())
                packets = schema.encode(frames[0], timetag)  # frame 0 has a beat
                packets_no_beat = schema.encode(frames[1], timetag)
                encode = _time_each(lambda frame: schema.encode(frame, ntp_timetag(time.time())), frames)
                with OscFeed([sink.getsockname()], schema) as feed:
                    send = _time_each(feed.process, frames)
                    errors = sum(stats.errors for stats in feed.stats)
                key = name + ("+orientations" if orientations else "")
                results["schemas"][key] = {
                    "encode": _summary(encode), "encode_and_send": _summary(send),
                    "packets_per_frame": len(packets_no_beat), "packets_per_beat_frame": len(packets),
                    "bytes_per_frame": sum(len(p) for p in packets_no_beat),
                    "max_packet_bytes": max(len(p) for p in packets + packets_no_beat), "send_errors": errors,
                }
        results["python_osc_builders_flat_encode"] = _summary(_python_osc_flat(frames))
        results["control_poll"] = _control_poll(100 if quick else 1000)
    finally:
        sink.close()
    return results


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m realtime.osc.bench", description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    print(json.dumps(run(parser.parse_args().quick), indent=2))


if __name__ == "__main__":
    main()
