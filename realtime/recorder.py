"""`--out DIR`: poses.npy, beats.txt and report.json, written as the show runs.

Every file is valid at every moment: poses.npy's header is rewritten in place with the frame count
after each flush, beats are appended line by line, and the report is replaced atomically. So an
interrupted show (Ctrl-C, SIGTERM, a crash) leaves what was danced.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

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
