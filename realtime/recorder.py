"""What a show leaves behind, written as it runs.

`ShowRecorder` (`--out DIR`): poses.npy, beats.txt and report.json. Every file is valid at every
moment: poses.npy's header is rewritten in place with the frame count after each flush, beats
follow their frames, and the report is replaced atomically. So an interrupted show (Ctrl-C,
SIGTERM, a crash, a full disk) leaves what was danced. The folder is locked for the show's life.

`AudioCapture` (`--record` of a live show): the audio the engine heard, streamed to a WAV file, so
the video can carry the sound it was danced to.
"""

from __future__ import annotations

import errno
import fcntl
import io
import json
import os
import queue
import tempfile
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


def _claim(directory: Path) -> int:
    """Creates the output folder if need be and locks it for this process (released when the
    descriptor closes, or the process dies): two shows never interleave their files."""
    try:
        directory.mkdir(parents=True, exist_ok=True)
        lock = os.open(directory, os.O_RDONLY | os.O_DIRECTORY)
    except OSError as error:
        raise OSError(f"cannot use {directory} as the output folder (--out): {error.strerror}") from None
    try:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(lock)
        raise OSError(f"{directory} is the output folder of another show that is running (--out): "
                      "stop that show or choose another folder") from None
    try:
        with tempfile.TemporaryFile(dir=directory):
            pass
    except OSError as error:
        os.close(lock)
        raise OSError(f"cannot write to the output folder {directory} (--out): {error.strerror}") from None
    return lock


def _write_all(file: io.FileIO, data: bytes) -> None:
    done = 0
    while done < len(data):  # an unbuffered write may take only part of it
        done += file.write(data[done:])


class ShowRecorder:
    """Claims the output folder for the show's life, then appends each frame's pose and beat.

    Constructing it checks and locks the folder but touches no file in it, so a show that fails
    to start leaves an earlier show's files as they were; `begin` starts the new files. Every
    `flush_every` frames the poses are appended, then poses.npy's header counts them, then their
    beats go to beats.txt: at any moment the header counts no more frames than the file holds and
    no beat lies past the last counted frame. A write that fails (a full disk) cuts the files back
    to the last whole flush and raises an OSError that names the file.
    """

    def __init__(self, directory: str | Path, joints: int = 21, flush_every: int = 25) -> None:
        self.directory = Path(directory)
        self._lock: int | None = _claim(self.directory)
        self.joints = joints
        self.flush_every = flush_every
        self.frames = 0  # frames on disk (and in the header)
        self._frame_bytes = joints * 3 * 4
        self._pending = bytearray()
        self._pending_beats: list[str] = []
        self._beat_bytes = 0  # bytes of beats.txt on disk
        self._poses: io.FileIO | None = None
        self._beats: io.FileIO | None = None

    def begin(self) -> None:
        """Start poses.npy and beats.txt (empty); the show is under way."""
        path = self.directory / "poses.npy"
        try:
            self._poses = open(path, "wb", buffering=0)
            path = self.directory / "beats.txt"
            self._beats = open(path, "wb", buffering=0)
            _write_all(self._poses, _npy_header(0, self.joints))
        except OSError as error:
            raise OSError(f"cannot write {path}: {error.strerror}") from None

    @property
    def pending_frames(self) -> int:
        return len(self._pending) // self._frame_bytes

    def process(self, pose: np.ndarray, beat_time: float | None) -> None:
        self._pending += np.ascontiguousarray(pose, dtype="<f4").tobytes()
        if beat_time is not None:
            self._pending_beats.append(f"{beat_time:.4f}\n")
        if self.pending_frames >= self.flush_every:
            self.flush()

    def flush(self, report: dict | None = None) -> None:
        """Write what is pending (and the report); on failure the files keep the last flush."""
        if self._poses is not None and self._pending:
            frames, beats = self.frames + self.pending_frames, "".join(self._pending_beats).encode()
            path = self.directory / "poses.npy"
            try:
                self._poses.seek(0, os.SEEK_END)
                _write_all(self._poses, bytes(self._pending))
                self._poses.seek(0)
                _write_all(self._poses, _npy_header(frames, self.joints))
                path = self.directory / "beats.txt"
                _write_all(self._beats, beats)
            except OSError as error:
                self._cut_back()
                raise OSError(f"cannot write {path}: {error.strerror}") from None
            self.frames, self._beat_bytes = frames, self._beat_bytes + len(beats)
            self._pending.clear()
            self._pending_beats.clear()
        if report is not None:
            self.write_report(report)

    def _cut_back(self) -> None:
        """Back to the last whole flush, and drop what was pending (the show is stopping)."""
        self._pending.clear()
        self._pending_beats.clear()
        try:
            self._poses.truncate(HEADER_BYTES + self.frames * self._frame_bytes)
            self._poses.seek(0)
            _write_all(self._poses, _npy_header(self.frames, self.joints))
            self._beats.truncate(self._beat_bytes)
            self._beats.seek(0, os.SEEK_END)
        except OSError:
            pass  # the files stay as the failed write left them; the error is already on its way

    def write_report(self, report: dict) -> None:
        """Replace report.json atomically. On a full disk, where the new copy has no room, the
        report is rewritten in place instead (in the space the previous one holds)."""
        path, tmp = self.directory / "report.json", self.directory / "report.json.tmp"
        text = json.dumps(report, indent=2).encode()
        try:
            tmp.write_bytes(text)
            os.replace(tmp, path)
        except OSError as error:
            tmp.unlink(missing_ok=True)
            if error.errno not in (errno.ENOSPC, errno.EDQUOT) or not path.is_file():
                raise OSError(f"cannot write {path}: {error.strerror}") from None
            try:
                with open(path, "r+b") as file:
                    file.write(text)
                    file.truncate()
            except OSError as again:
                raise OSError(f"cannot write {path}: {again.strerror}") from None

    def close(self, report: dict | None = None) -> None:
        """Flush everything, write the report (with the frames poses.npy holds), release the folder."""
        try:
            self.flush()
        finally:
            try:
                if report is not None:
                    self.write_report({**report, "poses_frames": self.frames})
            finally:
                self._release()

    def _release(self) -> None:
        """Close the files and unlock the folder."""
        for file in (self._poses, self._beats):
            if file is not None:
                file.close()
        self._poses = self._beats = None
        if self._lock is not None:
            os.close(self._lock)
            self._lock = None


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
