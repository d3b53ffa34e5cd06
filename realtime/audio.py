"""Audio in: a live sound-card source and a file source with one interface.

Both hand out `AudioBlock`s stamped with their position on the **sample clock** (samples since the
stream began), mixed to mono float32 and sanitised (NaN/inf replaced by silence, and counted), so
everything downstream runs identically live and on a file.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

import numpy as np
import soundfile as sf


class AudioInputError(RuntimeError):
    """A fatal input problem (missing file, unknown device), with a message fit for one line."""


@dataclass(frozen=True)
class AudioBlock:
    samples: np.ndarray  # float32 mono, finite
    start: int  # index of samples[0] on the sample clock
    sample_rate: int

    @property
    def end(self) -> int:
        return self.start + self.samples.size

    @property
    def time(self) -> float:
        """Start of the block in seconds on the sample clock."""
        return self.start / self.sample_rate


@dataclass
class InputHealth:
    """What went wrong with the input so far; counted, never raised (the show goes on)."""

    blocks: int = 0
    samples: int = 0
    nonfinite_samples: int = 0
    clipped_samples: int = 0
    silent_blocks: int = 0
    overflows: int = 0  # blocks the analysis thread was too slow to take (dropped, counted)
    xruns: int = 0  # input overflow/underflow flags from the audio driver
    dropouts: int = 0  # times the device vanished
    reconnects: int = 0

    CLIP_LEVEL: float = field(default=0.999, init=False, repr=False)

    def inspect(self, mono: np.ndarray) -> None:
        """Count problems in a mono block and make it finite, in place."""
        self.blocks += 1
        self.samples += mono.size
        if not mono.size:
            return
        low, high = float(mono.min()), float(mono.max())  # NaN propagates; no temporaries
        if not (np.isfinite(low) and np.isfinite(high)):
            bad = ~np.isfinite(mono)
            self.nonfinite_samples += int(np.count_nonzero(bad))
            mono[bad] = 0.0
            low, high = float(mono.min()), float(mono.max())
        peak = max(-low, high)
        if peak == 0.0:
            self.silent_blocks += 1
        elif peak >= self.CLIP_LEVEL:
            self.clipped_samples += int(np.count_nonzero(np.abs(mono) >= self.CLIP_LEVEL))

    def as_dict(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if not k.isupper()}


class FileSource:
    """Streams any file soundfile reads (wav, flac, ogg, mp3), mixed to mono, at its own rate.

    `realtime=True` paces blocks at the speed of the music (for replaying a file as if live);
    otherwise blocks come as fast as they are asked for.
    """

    def __init__(self, path: str | Path | BinaryIO, block_size: int = 1024, realtime: bool = False) -> None:
        if block_size < 1:
            raise ValueError("block_size must be >= 1")
        if isinstance(path, (str, Path)):
            self.path = Path(path)
            if not self.path.exists():
                raise AudioInputError(f"audio file not found: {self.path}")
            opened: str | BinaryIO = str(self.path)
        else:  # an open binary file, e.g. the synthesised demo groove
            self.path = Path(getattr(path, "name", "<stream>"))
            opened = path
        try:
            self._file = sf.SoundFile(opened)
        except (sf.LibsndfileError, RuntimeError, OSError) as err:
            raise AudioInputError(f"cannot read audio file {self.path}: {err}") from None
        if self._file.frames == 0:
            self._file.close()
            raise AudioInputError(f"audio file is empty: {self.path}")
        self.sample_rate = int(self._file.samplerate)
        self.channels = int(self._file.channels)
        self.frames = int(self._file.frames)
        self.block_size = block_size
        self.realtime = realtime
        self.health = InputHealth()
        self._position = 0
        # libsndfile 1.2.2 decodes VBR mp3 wrongly when read in chunks (silence or garbage after a
        # few reads; a whole-file read is right), so mp3 is decoded once up front.
        self._decoded: np.ndarray | None = None
        if self._file.format == "MP3":
            self._decoded = self._read_frames(self.frames)
        self._started_at: float | None = None
        self.finished = False

    @property
    def duration(self) -> float:
        return self.frames / self.sample_rate

    def read(self, timeout: float | None = None) -> AudioBlock | None:
        """The next block; None if paced and not yet due within `timeout`, or once the file is
        exhausted (then `finished` is True)."""
        if self.finished:
            return None
        if self.realtime and not self._wait_for_block_time(timeout):
            return None
        if self._decoded is not None:
            data = self._decoded[self._position:self._position + self.block_size]
        else:
            data = self._read_frames(self.block_size)
        if data.shape[0] == 0:
            self.close()
            return None
        mono = data[:, 0].copy() if self.channels == 1 else data.mean(axis=1, dtype=np.float32)
        self.health.inspect(mono)
        block = AudioBlock(mono, self._position, self.sample_rate)
        self._position += mono.size
        return block

    def _read_frames(self, count: int) -> np.ndarray:
        try:
            return self._file.read(count, dtype="float32", always_2d=True)
        except (sf.LibsndfileError, RuntimeError) as err:
            raise AudioInputError(f"cannot decode {self.path} at sample {self._position}: {err}") from None

    def _wait_for_block_time(self, timeout: float | None) -> bool:
        """Sleep until the next block is due (or `timeout` ends first); True once it is due."""
        now = time.monotonic()
        if self._started_at is None:
            self._started_at = now
        # A block is released once the music has "played" up to its end.
        due = self._started_at + (self._position + self.block_size) / self.sample_rate
        delay = due - now
        if timeout is not None and delay > timeout:
            time.sleep(max(timeout, 0.0))
            return False
        if delay > 0:
            time.sleep(delay)
        return True

    def close(self) -> None:
        self.finished = True
        self._file.close()

    def __enter__(self) -> FileSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def list_devices() -> list[dict]:
    """Every capture device PortAudio sees: index, name, host API, channels, default rate."""
    sd = _sounddevice()
    apis = sd.query_hostapis()
    return [
        {"index": i, "name": d["name"], "hostapi": apis[d["hostapi"]]["name"],
         "input_channels": d["max_input_channels"], "default_samplerate": d["default_samplerate"]}
        for i, d in enumerate(sd.query_devices()) if d["max_input_channels"] > 0
    ]


def _sounddevice():
    try:
        import sounddevice
    except OSError as err:  # PortAudio missing
        raise AudioInputError(f"live audio unavailable: {err} (apt-get install libportaudio2)") from None
    return sounddevice


def rescan_devices() -> None:
    """Make PortAudio enumerate devices again (a JACK server or USB card may have come or gone)."""
    sd = _sounddevice()
    sd._terminate()
    sd._initialize()


def resolve_device(device: int | str | None) -> int:
    """Map a device index, an exact or partial name, or None (default) to a capture device index."""
    devices = list_devices()
    if not devices:
        raise AudioInputError("no audio capture device found")
    if device is None:
        default = _sounddevice().default.device[0]
        if default is not None and default >= 0 and any(d["index"] == default for d in devices):
            return int(default)
        return devices[0]["index"]
    if isinstance(device, int) or str(device).isdigit():
        index = int(device)
        if any(d["index"] == index for d in devices):
            return index
        raise AudioInputError(f"no capture device with index {index} (see --list-devices)")
    exact = [d for d in devices if d["name"] == device]
    partial = [d for d in devices if str(device).lower() in d["name"].lower()]
    matches = exact or partial
    if len(matches) == 1 or exact:
        return matches[0]["index"]
    if not matches:
        raise AudioInputError(f"no capture device named {device!r} (see --list-devices)")
    names = ", ".join(repr(d["name"]) for d in matches)
    raise AudioInputError(f"capture device name {device!r} is ambiguous: {names}")


class SampleRing:
    """Single-producer single-consumer ring of mono samples, preallocated.

    The audio callback writes with `push` (copies into preallocated memory, never blocks, never
    allocates arrays); the analysis thread drains with `pop`. When the reader falls behind by more
    than the capacity, the oldest audio is dropped and counted: the sample clock still advances.
    """

    def __init__(self, capacity: int) -> None:
        self._data = np.zeros(capacity, dtype=np.float32)
        self.capacity = capacity
        self.written = 0  # total samples ever pushed: the sample clock of the producer
        self.read_pos = 0

    def push(self, mono: np.ndarray) -> None:
        n = mono.size
        if n > self.capacity:
            mono = mono[-self.capacity:]
            self.written += n - self.capacity
            n = self.capacity
        at = self.written % self.capacity
        first = min(n, self.capacity - at)
        self._data[at:at + first] = mono[:first]
        if first < n:
            self._data[:n - first] = mono[first:]
        self.written += n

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


class LiveSource:
    """Captures a sound card through sounddevice's InputStream.

    The callback only mixes to mono into a preallocated scratch buffer and pushes into a
    `SampleRing`. `read` runs on the analysis thread: it pops what arrived, stamps it with its
    sample-clock position, sanitises it, and reports stalls. When the device disappears the source
    reopens it by itself, keeping the sample clock monotonic (the gap is counted as a dropout).
    """

    STALL_SECONDS = 0.5
    RETRY_SECONDS = 1.0

    def __init__(self, device: int | str | None = None, sample_rate: int | None = None,
                 block_size: int = 256, channels: int = 1, buffer_seconds: float = 2.0) -> None:
        self._device_request = device
        self.device_index = resolve_device(device)
        info = _sounddevice().query_devices(self.device_index)
        self.device_name = str(info["name"])
        self.sample_rate = int(sample_rate or info["default_samplerate"])
        self.channels = max(1, min(channels, int(info["max_input_channels"])))
        self.block_size = block_size
        self.health = InputHealth()
        self._ring = SampleRing(int(buffer_seconds * self.sample_rate))
        self._scratch = np.zeros(max(block_size, 1) * 16, dtype=np.float32)
        self._status_flags = 0
        self._clock_offset = 0  # added to the ring's clock after a reconnect
        self._stream = None
        self._last_data = time.monotonic()
        self._lost_at: float | None = None
        self._next_retry = 0.0
        self._lock = threading.Lock()  # guards stream open/close, never taken by the callback
        self.connected = False
        self.finished = False
        self._open()

    # -- the real-time side ------------------------------------------------------------------
    def _callback(self, indata: np.ndarray, frames: int, time_info: object, status: object) -> None:
        if status:
            self._status_flags += 1
        if frames > self._scratch.size:  # larger than planned: take the slice we can hold
            indata = indata[-self._scratch.size:]
            frames = self._scratch.size
        mono = self._scratch[:frames]
        if indata.shape[1] == 1:
            mono[:] = indata[:, 0]
        else:
            np.mean(indata, axis=1, out=mono)
        self._ring.push(mono)

    # -- the analysis-thread side --------------------------------------------------------------
    def read(self, timeout: float | None = 0.1) -> AudioBlock | None:
        """Samples captured since the last call, or None if nothing arrived within `timeout`."""
        deadline = time.monotonic() + (timeout or 0.0)
        while True:
            if self.connected and self._ring.written > self._ring.read_pos:
                return self._take()
            self._watch()
            if time.monotonic() >= deadline:
                return None
            time.sleep(0.001)

    def _take(self) -> AudioBlock:
        start, mono, lost = self._ring.pop(self._ring.capacity)
        if lost:
            self.health.overflows += 1
        self.health.xruns = self._status_flags
        self._last_data = time.monotonic()
        self.health.inspect(mono)
        return AudioBlock(mono, start + self._clock_offset, self.sample_rate)

    def _watch(self) -> None:
        """Detect a vanished device and reopen it when it comes back."""
        now = time.monotonic()
        stream = self._stream
        if self.connected:
            inactive = stream is None or not stream.active
            if inactive or now - self._last_data > self.STALL_SECONDS:
                self._lose(now)
        elif now >= self._next_retry:
            self._next_retry = now + self.RETRY_SECONDS
            try:
                rescan_devices()
                self.device_index = resolve_device(self._device_request)
                self._open()
            except Exception:  # noqa: BLE001 - the device is still gone; try again later
                self._close_stream()

    def _lose(self, now: float) -> None:
        self.health.dropouts += 1
        self._lost_at = now
        self._close_stream()

    def _open(self) -> None:
        sd = _sounddevice()
        with self._lock:
            try:
                stream = sd.InputStream(device=self.device_index, samplerate=self.sample_rate,
                                        blocksize=self.block_size, channels=self.channels,
                                        dtype="float32", callback=self._callback)
            except sd.PortAudioError as err:
                raise AudioInputError(f"cannot open capture device {self.device_name!r}: {err}") from None
            if self._lost_at is not None:
                # Continue the sample clock across the dropout by the wall time it lasted.
                gap = int((time.monotonic() - self._lost_at) * self.sample_rate)
                self._clock_offset += self._ring.written + gap
                self.health.reconnects += 1
                self._lost_at = None
            self._ring = SampleRing(self._ring.capacity)
            try:
                stream.start()
            except sd.PortAudioError as err:
                stream.close()
                self._lost_at = time.monotonic()
                raise AudioInputError(f"cannot start capture device {self.device_name!r}: {err}") from None
            self._stream = stream
            self._last_data = time.monotonic()
            self.connected = True

    def _close_stream(self) -> None:
        with self._lock:
            self.connected = False
            stream, self._stream = self._stream, None
        if stream is not None:
            try:
                stream.abort()
                stream.close()
            except Exception:  # noqa: BLE001 - a dead device may fail to close; it is gone anyway
                pass

    @property
    def position(self) -> int:
        """Current sample-clock position of the capture (what has been captured so far)."""
        return self._ring.written + self._clock_offset

    def close(self) -> None:
        self.finished = True
        self._close_stream()

    def __enter__(self) -> LiveSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
