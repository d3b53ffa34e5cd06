"""Audio in: a live sound-card source and a file source with one interface.

Both hand out `AudioBlock`s stamped with their position on the **sample clock** (samples since the
stream began), mixed to mono float32 and sanitised (NaN/inf replaced by silence, and counted), so
everything downstream runs identically live and on a file.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from multiprocessing import shared_memory
from pathlib import Path
from typing import BinaryIO, Protocol, runtime_checkable

import numpy as np
import soundfile as sf

from realtime.capture import CHANNELS, FAILED, FLAGS, RATE, RUNNING, STARTING, STATE, SampleRing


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


class AudioReadError(AudioInputError):
    """The audio stopped decoding part-way (a damaged or truncated file)."""


@runtime_checkable
class SampleStream(Protocol):
    """Where a FileSource's samples come from: a file's decoder or a synthesiser (the demo groove)."""

    name: str
    sample_rate: int
    frames: int  # the length it announces (a header's count: the decode may end short of it)

    def read(self, count: int) -> np.ndarray:
        """The next `count` mono float32 samples, fewer at the end; raises AudioReadError."""

    def close(self) -> None: ...


class _SoundfileStream:
    """wav, flac, ogg (and anything else libsndfile reads, mp3 aside) through libsndfile."""

    def __init__(self, file: sf.SoundFile, name: str, announced: int | None) -> None:
        self._file = file
        self.name = name
        self.sample_rate = int(file.samplerate)
        self.channels = int(file.channels)
        self.frames = int(file.frames) if announced is None else announced

    def read(self, count: int) -> np.ndarray:
        try:
            data = self._file.read(count, dtype="float32", always_2d=True)
        except (sf.LibsndfileError, RuntimeError) as err:
            raise AudioReadError(str(err) or "read error") from None
        return np.ascontiguousarray(data[:, 0]) if self.channels == 1 else data.mean(axis=1, dtype=np.float32)

    def close(self) -> None:
        self._file.close()


class _FfmpegStream:
    """mp3 through an ffmpeg process, streamed. libsndfile 1.2.2 decodes some VBR mp3s wrongly when
    read in chunks (a whole-file read is right, but holds the whole song: 387 MB for 10 minutes);
    ffmpeg's decode agrees with that whole-file read to within 6e-6 (tests/test_audio_file.py)."""

    def __init__(self, path: Path, sample_rate: int, channels: int, frames: int) -> None:
        import imageio_ffmpeg

        self.name = str(path)
        self.sample_rate, self.channels, self.frames = sample_rate, channels, frames
        self._errors = tempfile.TemporaryFile()  # a file, not a pipe: ffmpeg never blocks on it
        self._process = subprocess.Popen(
            [imageio_ffmpeg.get_ffmpeg_exe(), "-nostdin", "-loglevel", "error", "-i", str(path),
             "-map", "0:a:0", "-f", "f32le", "-acodec", "pcm_f32le", "pipe:1"],
            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=self._errors)

    def read(self, count: int) -> np.ndarray:
        frame_bytes = 4 * self.channels
        data = self._process.stdout.read(count * frame_bytes)
        if len(data) < count * frame_bytes and self._process.wait() != 0:
            self._errors.seek(0)
            raise AudioReadError(_last_line(self._errors.read().decode(errors="replace")) or "ffmpeg failed")
        samples = np.frombuffer(data, "<f4", count=len(data) // frame_bytes * self.channels)
        if self.channels == 1:
            return samples.copy()
        return samples.reshape(-1, self.channels).mean(axis=1, dtype=np.float32)

    def close(self) -> None:
        if self._process.poll() is None:
            self._process.kill()
        self._process.wait()
        self._process.stdout.close()
        self._errors.close()


# Bytes per sample of the uncompressed WAV subtypes (where the data size gives the frame count).
_SAMPLE_BYTES = {"PCM_U8": 1, "PCM_S8": 1, "ULAW": 1, "ALAW": 1, "PCM_16": 2, "PCM_24": 3, "PCM_32": 4,
                 "FLOAT": 4, "DOUBLE": 8}


def _announced_wav_frames(path: Path, block_align: int) -> int | None:
    """The frame count a WAV's `data` chunk header announces (libsndfile reports what the file
    holds instead, so a cut WAV would pass for a short one); None where there is no such count."""
    with open(path, "rb") as file:
        if file.read(4) != b"RIFF" or file.read(4) == b"" or file.read(4) != b"WAVE":
            return None
        while len(header := file.read(8)) == 8:
            size = int.from_bytes(header[4:], "little")
            if header[:4] == b"data":
                return None if size in (0, 0xFFFFFFFF) else size // max(block_align, 1)
            file.seek(size + (size & 1), os.SEEK_CUR)
    return None


def _ogg_is_complete(path: Path) -> bool:
    """Whether an Ogg file's last page carries the end-of-stream flag (a cut file's does not)."""
    with open(path, "rb") as file:
        file.seek(max(0, path.stat().st_size - 65536))
        tail = file.read()
    at = tail.rfind(b"OggS")
    return at < 0 or at + 5 >= len(tail) or bool(tail[at + 5] & 0x04)


def open_audio(path: str | Path | BinaryIO) -> tuple[SampleStream, str | None]:
    """The sample stream of an audio file, and a note if the file looks cut short."""
    if isinstance(path, (str, Path)):
        path = Path(path)
        if not path.exists():
            raise AudioInputError(f"audio file not found: {path}")
        name, opened = str(path), str(path)
    else:  # an open binary file
        name, opened = getattr(path, "name", "<stream>"), path
    try:
        file = sf.SoundFile(opened)
    except (sf.LibsndfileError, RuntimeError, OSError) as err:
        raise AudioInputError(f"cannot read audio file {name}: {err}") from None
    if file.frames == 0:
        file.close()
        raise AudioInputError(f"audio file is empty: {name}")
    if not isinstance(path, Path):
        return _SoundfileStream(file, name, None), None
    if file.format == "MP3":
        file.close()
        return _FfmpegStream(path, int(file.samplerate), int(file.channels), int(file.frames)), None
    announced, note = None, None
    width = _SAMPLE_BYTES.get(file.subtype)
    if file.format in ("WAV", "WAVEX") and width is not None:
        announced = _announced_wav_frames(path, file.channels * width)
        if announced is not None and announced <= file.frames:
            announced = None
    elif file.format == "OGG" and not _ogg_is_complete(path):
        note = "it ends without its end-of-stream page (cut short?)"
    return _SoundfileStream(file, name, announced), note


class FileSource:
    """Streams an audio file (wav, flac, ogg, mp3), or any SampleStream, mixed to mono, at its own
    rate, in constant memory.

    `realtime=True` paces blocks at the speed of the music (for replaying a file as if live);
    otherwise blocks come as fast as they are asked for. `duration` stops it after that many
    seconds. The file is decoded and mixed down a chunk of whole blocks at a time, and blocks are
    slices of it: one libsndfile call per block cost more than the analysis of a small block.

    A file that stops decoding part-way ends the source there, with `error` saying where; one
    that decodes shorter than its header announces ends normally, with `warning` saying so.
    """

    CHUNK_FRAMES = 1 << 16  # frames decoded at once (rounded to whole blocks)
    # Block for replay as fast as it goes: the analysis batches a block's hops and frames, so bigger
    # blocks cost less per frame (the dance is the same at any block size).
    FAST_BLOCK = 1 << 16

    def __init__(self, path: str | Path | BinaryIO | SampleStream, block_size: int = 1024,
                 realtime: bool = False, duration: float | None = None) -> None:
        if block_size < 1:
            raise ValueError("block_size must be >= 1")
        if isinstance(path, SampleStream):
            self._stream, self._note = path, None
        else:
            self._stream, self._note = open_audio(path)
        self.path = Path(self._stream.name)
        self.sample_rate = int(self._stream.sample_rate)
        self.frames = int(self._stream.frames)
        self._limit = self.frames if duration is None else min(self.frames, int(duration * self.sample_rate))
        self.block_size = block_size
        self.realtime = realtime
        self.health = InputHealth()
        self.error: str | None = None
        self.warning: str | None = None
        self._position = 0
        self._decoded = 0
        self._chunk_frames = block_size * max(1, self.CHUNK_FRAMES // block_size)
        self._chunk = np.zeros(0, np.float32)  # decoded mono samples from _chunk_start on
        self._chunk_start = 0
        self._started_at: float | None = None
        self.finished = False

    @property
    def duration(self) -> float:
        return self.frames / self.sample_rate

    def read(self, timeout: float | None = None, at_least: int = 1) -> AudioBlock | None:
        """The next block (`block_size` samples, or `at_least` if more); None if paced and not yet
        due within `timeout`, or once the file is exhausted (then `finished` is True)."""
        if self.finished:
            return None
        size = min(max(self.block_size, at_least), self._limit - self._position)
        if size <= 0:
            self._end_of_audio()
            return None
        if self.realtime and not self._wait_for_block_time(timeout, size):
            return None
        at = self._position - self._chunk_start
        if at + size > self._chunk.size:  # top the decoded chunk up to hold the whole block
            more = self._decode(max(self._chunk_frames, size))
            self._chunk, self._chunk_start = np.concatenate((self._chunk[at:], more)), self._position
            at = 0
            if self._chunk.size == 0:
                self._end_of_audio()
                return None
        mono = self._chunk[at:at + size]
        self.health.inspect(mono)
        block = AudioBlock(mono, self._position, self.sample_rate)
        self._position += mono.size
        return block

    def _decode(self, count: int) -> np.ndarray:
        """The next `count` frames (fewer at the end), mixed to mono; a new array each time, since
        the blocks handed out are views of it. A decode error ends the audio there."""
        try:
            samples = self._stream.read(count)
        except AudioReadError as err:
            self.error = (f"{self.path}: the audio stopped decoding at {self._decoded / self.sample_rate:.2f} s "
                          f"of {self.duration:.2f} s ({err})")
            return np.zeros(0, np.float32)
        self._decoded += samples.size
        return samples

    def _end_of_audio(self) -> None:
        """The audio ended (or `duration` did): say so if the file ended short of its header."""
        self.close()
        if self.error is not None or self._limit < self.frames <= self._position:
            return
        held = f"{self._position / self.sample_rate:.2f} s"
        if self._limit - self._position > self.sample_rate // 20:  # over 50 ms missing: not rounding
            self.warning = f"{self.path} is truncated: it decoded to {held} of the {self.duration:.2f} s its header announces"
        elif self._note is not None:
            self.warning = f"{self.path}: {self._note}; danced the {held} it holds"

    def _wait_for_block_time(self, timeout: float | None, size: int) -> bool:
        """Sleep until the next block is due (or `timeout` ends first); True once it is due."""
        now = time.monotonic()
        if self._started_at is None:
            self._started_at = now
        # A block is released once the music has "played" up to its end.
        due = self._started_at + (self._position + size) / self.sample_rate
        delay = due - now
        if timeout is not None and delay > timeout:
            time.sleep(max(timeout, 0.0))
            return False
        if delay > 0:
            time.sleep(delay)
        return True

    def close(self) -> None:
        if not self.finished:
            self.finished = True
            self._stream.close()

    def __enter__(self) -> FileSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def list_devices() -> list[dict]:
    """Every capture device PortAudio sees: index, name, host API, channels, default rate.

    Asked in a short-lived capture process (see realtime/capture.py for why not in this one).
    """
    done = subprocess.run([sys.executable, "-m", "realtime.capture", "--list"], capture_output=True,
                          text=True, timeout=30, env=_capture_env())
    if done.returncode != 0:
        raise AudioInputError(_last_line(done.stderr) or "cannot list audio devices")
    return json.loads(done.stdout)


def _capture_env() -> dict[str, str]:
    # Never let libjack autostart a server (it would try a real sound card and hang for seconds).
    return {**os.environ, "JACK_NO_START_SERVER": "1"}


def _last_line(text: str) -> str:
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    return lines[-1] if lines else ""


class LiveSource:
    """Captures a sound card; the stream callback runs in a capture process (realtime/capture.py).

    The callback only mixes to mono and pushes into a shared-memory `SampleRing`. `read` runs on
    the analysis thread: it pops what arrived, stamps it with its sample-clock position, sanitises
    it, and watches the capture process. When the device disappears (no samples for
    STALL_SECONDS, or the process ends) the source kills the capture process, counts a dropout,
    and starts a new one every RETRY_SECONDS until the device is back; the sample clock stays
    monotonic across the gap (advanced by the wall time it lasted).
    """

    STALL_SECONDS = 0.5
    RETRY_SECONDS = 1.0
    START_TIMEOUT = 15.0

    def __init__(self, device: int | str | None = None, sample_rate: int | None = None,
                 block_size: int = 256, channels: int = 1, buffer_seconds: float = 2.0) -> None:
        self._device_request = None if device is None else str(device)
        self.block_size = block_size
        self.channels = channels
        self.sample_rate = int(sample_rate or 0)
        self.health = InputHealth()
        self._buffer_seconds = buffer_seconds
        self._process: subprocess.Popen | None = None
        self._memory: shared_memory.SharedMemory | None = None
        self._ring: SampleRing | None = None
        self._clock_offset = 0
        self._flags_before = 0
        self._last_data = time.monotonic()
        self._lost_at: float | None = None
        self._next_retry = 0.0
        self.connected = False
        self.finished = False
        self.device_name = str(device or "default")
        self._start(wait=True)

    def _start(self, wait: bool) -> None:
        """Launch a capture process; with `wait`, block until it runs or fail with its reason."""
        rate_hint = self.sample_rate or 48000
        capacity = int(self._buffer_seconds * max(rate_hint, 48000))
        memory = shared_memory.SharedMemory(create=True, size=SampleRing.nbytes(capacity))
        ring = SampleRing(capacity, memory.buf)
        ring.header[:] = 0
        cmd = [sys.executable, "-m", "realtime.capture", "--ring", memory.name, "--capacity", str(capacity),
               "--block-size", str(self.block_size), "--channels", str(self.channels)]
        if self._device_request is not None:
            cmd += ["--device", self._device_request]
        if self.sample_rate:
            cmd += ["--sample-rate", str(self.sample_rate)]
        process = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                   stderr=subprocess.PIPE, text=True, env=_capture_env())
        self._process, self._memory, self._ring = process, memory, ring
        self._started_at = time.monotonic()
        if wait:
            deadline = time.monotonic() + self.START_TIMEOUT
            while ring.header[STATE] == STARTING and process.poll() is None and time.monotonic() < deadline:
                time.sleep(0.01)
            if ring.header[STATE] != RUNNING:
                reason = self._stop_process()
                raise AudioInputError(reason or "the capture device did not start")
            self._on_running()

    def _on_running(self) -> None:
        ring = self._ring
        self.sample_rate = int(ring.header[RATE])
        self.channels = int(ring.header[CHANNELS])
        info = json.loads(self._process.stdout.readline() or "{}")
        self.device_name = info.get("device", self.device_name)
        if self._lost_at is not None:
            gap = int((time.monotonic() - self._lost_at) * self.sample_rate)
            self._clock_offset += gap
            self.health.reconnects += 1
            self._lost_at = None
        self._last_data = time.monotonic()
        self.connected = True

    def _stop_process(self) -> str:
        """Kill the capture process (it may be stuck inside PortAudio) and free its ring."""
        process, self._process = self._process, None
        reason = ""
        if process is not None:
            if process.poll() is None:
                process.kill()
            try:
                _, err = process.communicate(timeout=5)
                reason = _last_line(err or "")
            except subprocess.TimeoutExpired:
                pass
        if self._ring is not None:
            self._clock_offset += self._ring.written
            self._flags_before += int(self._ring.header[FLAGS])
        self._ring = None
        if self._memory is not None:
            self._memory.close()
            self._memory.unlink()
            self._memory = None
        self.connected = False
        return reason

    # -- the analysis-thread side --------------------------------------------------------------
    POLL_SECONDS = 0.0005

    def read(self, timeout: float | None = 0.1, at_least: int = 1) -> AudioBlock | None:
        """Samples captured since the last call, once there are `at_least` of them; what there is
        when `timeout` ends first; None if nothing arrived by then."""
        now = time.monotonic()
        deadline = now + (timeout or 0.0)
        while True:
            ring = self._ring
            waiting = ring.written - ring.read_pos if self.connected and ring is not None else 0
            if waiting >= at_least or (waiting and now >= deadline):
                return self._take(ring)
            self._watch()
            if now >= deadline:
                return None
            # sleep until about when the missing samples are due, then poll finely
            missing = (at_least - waiting) / max(self.sample_rate, 1)
            time.sleep(min(max(missing - 0.002, self.POLL_SECONDS), max(deadline - now, 0.0)))
            now = time.monotonic()

    def _take(self, ring: SampleRing) -> AudioBlock:
        start, mono, lost = ring.pop(ring.capacity)
        if lost:
            self.health.overflows += 1
        self.health.xruns = self._flags_before + int(ring.header[FLAGS])
        self._last_data = time.monotonic()
        self.health.inspect(mono)
        return AudioBlock(mono, start + self._clock_offset, self.sample_rate)

    def _watch(self) -> None:
        now = time.monotonic()
        if self.connected:
            if self._process.poll() is not None or now - self._last_data > self.STALL_SECONDS:
                self.health.dropouts += 1
                self._stop_process()
                self._lost_at = now
                self._next_retry = now + self.RETRY_SECONDS
            return
        if self._process is None:
            if now >= self._next_retry:
                self._start(wait=False)
            return
        state = self._ring.header[STATE]
        if state == RUNNING:
            self._on_running()
        elif state == FAILED or self._process.poll() is not None or now - self._started_at > self.START_TIMEOUT:
            self._stop_process()
            self._next_retry = now + self.RETRY_SECONDS

    @property
    def position(self) -> int:
        """Current sample-clock position of the capture (what has been captured so far)."""
        if self._lost_at is not None:
            return self._clock_offset + int((time.monotonic() - self._lost_at) * max(self.sample_rate, 1))
        return self._clock_offset + (self._ring.written if self._ring is not None else 0)

    def close(self) -> None:
        self.finished = True
        self._stop_process()

    def __enter__(self) -> LiveSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
