"""The capture process: sounddevice's InputStream callback writing into a shared-memory ring.

Capture lives in its own process so that (1) the real-time callback never waits for the engine's
or the renderer's GIL, and (2) a device that vanishes cannot hang the show: PortAudio's JACK host
API blocks forever in abort/close/terminate once the server is gone, so the show kills this process
and starts a new one instead. Device listing runs here too, for the same reason.

`python -m realtime.capture --list` prints the capture devices as JSON;
`python -m realtime.capture --ring NAME --capacity N ...` captures into ring NAME.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from multiprocessing import resource_tracker, shared_memory

import numpy as np

HEADER_WORDS = 8  # int64: written, status flags, state, heartbeat ns, sample rate, channels
WRITTEN, FLAGS, STATE, HEARTBEAT, RATE, CHANNELS = range(6)
STARTING, RUNNING, FAILED = 0, 1, 2


class SampleRing:
    """Single-producer single-consumer ring of mono float32 samples.

    The producer (the audio callback) copies into preallocated memory and then advances `written`,
    the sample clock; it never blocks and never allocates. The consumer keeps its own read position;
    if it falls more than `capacity` behind, the oldest audio is lost and counted, while the sample
    clock keeps advancing. Backed by a numpy buffer, or by shared memory across processes.
    """

    def __init__(self, capacity: int, buffer: memoryview | None = None) -> None:
        size = HEADER_WORDS * 8 + capacity * 4
        if buffer is None:
            buffer = memoryview(bytearray(size))
        self.header = np.ndarray((HEADER_WORDS,), dtype=np.int64, buffer=buffer)
        self._data = np.ndarray((capacity,), dtype=np.float32, buffer=buffer, offset=HEADER_WORDS * 8)
        self.capacity = capacity
        self.read_pos = 0

    @staticmethod
    def nbytes(capacity: int) -> int:
        return HEADER_WORDS * 8 + capacity * 4

    @property
    def written(self) -> int:
        return int(self.header[WRITTEN])

    def push(self, mono: np.ndarray) -> None:
        n = mono.size
        written = int(self.header[WRITTEN])
        if n > self.capacity:
            mono = mono[-self.capacity:]
            written += n - self.capacity
            n = self.capacity
        at = written % self.capacity
        first = min(n, self.capacity - at)
        self._data[at:at + first] = mono[:first]
        if first < n:
            self._data[:n - first] = mono[first:]
        self.header[WRITTEN] = written + n  # publish after the data is in place

    def pop(self, max_samples: int) -> tuple[int, np.ndarray, int]:
        """(start on the sample clock, samples, how many were lost to overrun) since the last pop."""
        written = self.written
        lost = max(0, written - self.read_pos - self.capacity)
        start = self.read_pos + lost
        n = min(written - start, max_samples)
        at = start % self.capacity
        first = min(n, self.capacity - at)
        out = np.empty(n, dtype=np.float32)
        out[:first] = self._data[at:at + first]
        out[first:] = self._data[:n - first]
        self.read_pos = start + n
        return start, out, lost


def list_devices_here() -> list[dict]:
    """Capture devices as PortAudio in this process sees them."""
    import sounddevice as sd

    apis = sd.query_hostapis()
    return [
        {"index": i, "name": d["name"], "hostapi": apis[d["hostapi"]]["name"],
         "input_channels": d["max_input_channels"], "default_samplerate": d["default_samplerate"],
         "default": i == sd.default.device[0]}
        for i, d in enumerate(sd.query_devices()) if d["max_input_channels"] > 0
    ]


def resolve_device(device: str | None, devices: list[dict]) -> dict:
    """A device index, an exact or partial name, or None (the default) -> the device's entry."""
    if not devices:
        raise LookupError("no audio capture device found")
    if device is None:
        return next((d for d in devices if d["default"]), devices[0])
    if str(device).isdigit():
        match = [d for d in devices if d["index"] == int(device)]
        if match:
            return match[0]
        raise LookupError(f"no capture device with index {device} (see --list-devices)")
    exact = [d for d in devices if d["name"] == device]
    partial = [d for d in devices if str(device).lower() in d["name"].lower()]
    matches = exact or partial
    if len(matches) == 1 or exact:
        return matches[0]
    if not matches:
        raise LookupError(f"no capture device named {device!r} (see --list-devices)")
    names = ", ".join(repr(d["name"]) for d in matches)
    raise LookupError(f"capture device name {device!r} is ambiguous: {names}")


def capture(ring_name: str, capacity: int, device: str | None, sample_rate: int | None,
            block_size: int, channels: int) -> int:
    """Runs until the stream dies or the parent goes away; the exit code says why."""
    import sounddevice as sd

    memory = shared_memory.SharedMemory(name=ring_name)
    # The show owns the segment: stop Python's resource tracker from unlinking it when we exit.
    resource_tracker.unregister(memory._name, "shared_memory")
    ring = SampleRing(capacity, memory.buf)
    try:
        entry = resolve_device(device, list_devices_here())
    except LookupError as error:
        print(error, file=sys.stderr, flush=True)
        ring.header[STATE] = FAILED
        return 2
    rate = int(sample_rate or entry["default_samplerate"])
    channels = max(1, min(channels, int(entry["input_channels"])))
    scratch = np.zeros(max(block_size, 1) * 16, dtype=np.float32)

    def callback(indata: np.ndarray, frames: int, time_info: object, status: object) -> None:
        if status:
            ring.header[FLAGS] += 1
        if frames > scratch.size:
            indata, frames = indata[-scratch.size:], scratch.size
        mono = scratch[:frames]
        if indata.shape[1] == 1:
            mono[:] = indata[:, 0]
        else:
            np.mean(indata, axis=1, out=mono)
        ring.push(mono)

    try:
        stream = sd.InputStream(device=entry["index"], samplerate=rate, blocksize=block_size,
                                channels=channels, dtype="float32", callback=callback)
        stream.start()
    except sd.PortAudioError as error:
        print(f"cannot open capture device {entry['name']!r}: {error}", file=sys.stderr, flush=True)
        ring.header[STATE] = FAILED
        return 2
    ring.header[RATE] = rate
    ring.header[CHANNELS] = channels
    print(json.dumps({"device": entry["name"], "sample_rate": rate, "channels": channels}), flush=True)
    ring.header[STATE] = RUNNING
    parent = os.getppid()
    while stream.active and os.getppid() == parent:  # end with the show, never outlive it
        ring.header[HEARTBEAT] = time.monotonic_ns()
        time.sleep(0.05)
    ring.header[STATE] = FAILED
    return 3


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m realtime.capture", description=__doc__.splitlines()[0])
    parser.add_argument("--list", action="store_true", help="print capture devices as JSON and exit")
    parser.add_argument("--ring")
    parser.add_argument("--capacity", type=int, default=96000)
    parser.add_argument("--device")
    parser.add_argument("--sample-rate", type=int)
    parser.add_argument("--block-size", type=int, default=256)
    parser.add_argument("--channels", type=int, default=1)
    args = parser.parse_args(argv)
    try:
        if args.list:
            print(json.dumps(list_devices_here()))
            return 0
        if not args.ring:
            parser.error("--ring is required unless --list")
        return capture(args.ring, args.capacity, args.device, args.sample_rate, args.block_size,
                       args.channels)
    except OSError as error:  # PortAudio library missing
        print(f"live audio unavailable: {error} (apt-get install libportaudio2)", file=sys.stderr)
        return 2


if __name__ == "__main__":
    # Skip sounddevice's atexit Pa_Terminate: it hangs forever if the JACK server has died.
    code = main()
    sys.stdout.flush()
    os._exit(code)
