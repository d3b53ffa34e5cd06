"""Helpers for the OSC tests: shared-data location, free ports, and a live `oscdump` reader."""
from __future__ import annotations

import os
import queue
import shlex
import shutil
import socket
import subprocess
import threading
import time
from pathlib import Path

import pytest

from realtime.osc.codec import encode_message

OSCDUMP = shutil.which("oscdump")
OSCSEND = shutil.which("oscsend")
needs_liblo = pytest.mark.skipif(OSCDUMP is None or OSCSEND is None,
                                 reason="liblo-tools (oscdump/oscsend) not installed: apt-get install liblo-tools")


def shared_dir() -> Path:
    return Path(os.environ.get("CHOREO_SHARED", Path(__file__).resolve().parents[1].parent / "shared"))


def motion_files() -> list[Path]:
    return sorted((shared_dir() / "data" / "tang2018" / "motion").glob("*.npy"))


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


class OscDump:
    """Runs liblo's `oscdump` on a free loopback port and yields its parsed lines.

    oscdump prints `TIMETAG ADDRESS TYPES ARGS...` per message (floats as %f, strings quoted);
    `-L` plus `stdbuf -oL` make it line-buffered into our pipe.
    """

    def __init__(self) -> None:
        self.port = free_udp_port()
        command = [OSCDUMP, "-L", str(self.port)]
        if shutil.which("stdbuf"):
            command = ["stdbuf", "-oL", *command]
        self.process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self.lines: queue.Queue[str] = queue.Queue()
        threading.Thread(target=self._pump, daemon=True).start()
        self._wait_ready()

    def _pump(self) -> None:
        for line in self.process.stdout:
            self.lines.put(line.rstrip("\n"))

    def _wait_ready(self) -> None:
        """Send a probe until oscdump echoes it (it prints nothing when it starts)."""
        probe = encode_message("/osc_test/ready", "")
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sender:
            deadline = time.monotonic() + 10
            while time.monotonic() < deadline:
                sender.sendto(probe, ("127.0.0.1", self.port))
                try:
                    while "/osc_test/ready" not in self.lines.get(timeout=0.1):
                        pass
                    break
                except queue.Empty:
                    continue
            else:
                raise RuntimeError(f"oscdump did not start on port {self.port}")
        time.sleep(0.05)
        while not self.lines.empty():  # drop the surplus probes
            self.lines.get_nowait()

    def read_until(self, address: str, timeout: float = 10.0) -> list[list[str]]:
        """Parsed lines ([timetag, address, types, *args]) up to and including `address`."""
        parsed: list[list[str]] = []
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=0.1)
            except queue.Empty:
                continue
            fields = shlex.split(line)
            if fields and fields[1:2] == ["/osc_test/ready"]:
                continue
            parsed.append(fields)
            if len(fields) > 1 and fields[1] == address:
                return parsed
        raise AssertionError(f"oscdump never printed {address}; got {len(parsed)} lines: {parsed[-3:]}")

    def send_marker(self, address: str = "/osc_test/done") -> None:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sender:
            sender.sendto(encode_message(address, ""), ("127.0.0.1", self.port))

    def close(self) -> None:
        self.process.terminate()
        try:
            self.process.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
