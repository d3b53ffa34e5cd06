"""What a show leaves behind, written as it runs.

`ShowRecorder` (`--out DIR`): poses.npy, beats.txt and report.json. Every file is valid at every
moment: poses.npy's header is rewritten in place with the frame count after each flush, beats are
appended line by line, and the report is replaced atomically. So an interrupted show (Ctrl-C,
SIGTERM, a crash) leaves what was danced.

`AudioCapture` (`--record` of a live show): the audio the engine heard, streamed to a WAV file, so
the video can carry the sound it was danced to.
"""

from __future__ import annotations

import json
import os
import queue
import threading
from pathlib import Path

import numpy as np
import soundfile as sf

from realtime.audio import AudioBlock

HEADER_BYTES = 128  # fixed, so the header can be rewritten in place as frames are added


def _npy_header(frames: int, joints: int) -> bytes:
    text = f"{{'descr': '<f4', 'fortran_order': False, 'shape': ({frames}, {joints}, 3), }}"
    body = text.ljust(HEADER_BYTES - 10 - 1) + "\n"
    return b"\x93NUMPY\x01\x00" + len(body).to_bytes(2, "little") + body.encode("latin1")


class ShowRecorder:
    """Appends each frame's pose and each beat; `flush` makes the files describe all of it."""

    def __init__(self, directory: str | Path, joints: int = 21, flush_every: int = 25) -> None:
        self.directory = Path(directory)
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
            self._poses = open(self.directory / "poses.npy", "wb")
            self._beats = open(self.directory / "beats.txt", "w")
        except OSError as error:
            raise OSError(f"cannot write to output folder {self.directory}: {error.strerror}") from None
        self.joints = joints
        self.flush_every = flush_every
        self.frames = 0
        self._poses.write(_npy_header(0, joints))

    def process(self, pose: np.ndarray, beat_time: float | None) -> None:
        self._poses.write(np.ascontiguousarray(pose, dtype="<f4").tobytes())
        self.frames += 1
        if beat_time is not None:
            self._beats.write(f"{beat_time:.4f}\n")
        if self.frames % self.flush_every == 0:
            self.flush()

    def flush(self, report: dict | None = None) -> None:
        end = self._poses.tell()
        self._poses.seek(0)
        self._poses.write(_npy_header(self.frames, self.joints))
        self._poses.seek(end)
        self._poses.flush()
        self._beats.flush()
        if report is not None:
            self.write_report(report)

    def write_report(self, report: dict) -> None:
        tmp = self.directory / "report.json.tmp"
        tmp.write_text(json.dumps(report, indent=2))
        os.replace(tmp, self.directory / "report.json")

    def close(self, report: dict | None = None) -> None:
        if self._poses.closed:
            return
        self.flush(report)
        self._poses.close()
        self._beats.close()


class AudioCapture:
    """Streams every block the engine hears into a 16-bit WAV (RF64: no 4 GB limit), at its place
    on the sample clock, counted from the first block.

    The engine thread only copies the block into a bounded queue, so a slow disk never delays a
    frame: when `max_blocks` are already waiting the block is dropped (counted in `dropped`) and,
    like a capture-device gap, becomes silence in the file, which keeps the sound in step with the
    frames danced meanwhile. Memory stays bounded by the queue however long the show runs.
    """

    SILENCE_CHUNK = 1 << 16

    def __init__(self, path: str | Path, sample_rate: int, max_blocks: int = 256) -> None:
        self.path = Path(path)
        self.sample_rate = sample_rate
        try:
            self._file = sf.SoundFile(str(self.path), "w", samplerate=sample_rate, channels=1,
                                      format="RF64", subtype="PCM_16")
        except (OSError, RuntimeError) as error:
            raise OSError(f"cannot write the captured audio to {self.path}: {error}") from None
        self._queue: queue.Queue = queue.Queue(maxsize=max_blocks)
        self._origin: int | None = None
        self.dropped = 0
        self.written = 0  # samples in the file (the writer thread's count)
        self._writer = threading.Thread(target=self._write_all, name="choreo-audio-capture", daemon=True)
        self._writer.start()

    def process(self, block: AudioBlock) -> None:
        """Queue one block (engine thread; never blocks)."""
        if self._origin is None:
            self._origin = block.start
        try:
            self._queue.put_nowait((block.start - self._origin, block.samples.copy()))
        except queue.Full:
            self.dropped += 1

    def reset(self) -> None:
        """Count the sample clock from the next block again (a new take into the same file)."""
        self._origin = None

    def _write_all(self) -> None:
        while (item := self._queue.get()) is not None:
            at, samples = item
            if at < self.written:  # a new take, or overlap: append, never overwrite
                at = self.written
            while self.written < at:
                gap = min(at - self.written, self.SILENCE_CHUNK)
                self._file.write(np.zeros(gap, np.float32))
                self.written += gap
            self._file.write(np.clip(samples, -1.0, 1.0))
            self.written += samples.size

    def close(self) -> Path:
        """Write what is queued, finish the file, and return its path."""
        if self._writer.is_alive():
            self._queue.put(None)
            self._writer.join()
        if not self._file.closed:
            self._file.close()
        return self.path
