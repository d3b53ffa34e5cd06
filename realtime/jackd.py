"""A JACK dummy server and a JACK player: a real audio device with a real-time clock, no sound card.

Tests and benchmarks use these to push known audio through PortAudio exactly as a sound card
would. `python -m realtime.jackd play FILE --to PORT` plays a file into a port from a second
process.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np


class JackServer:
    """`jackd -d dummy` under its own name, so it never touches a user's JACK server."""

    def __init__(self, name: str | None = None, sample_rate: int = 48000, period: int = 256) -> None:
        if shutil.which("jackd") is None:
            raise RuntimeError("jackd not found (apt-get install --no-install-recommends jackd2)")
        self.name = name or f"choreo-{os.getpid()}"
        self.sample_rate = sample_rate
        self.period = period
        self._process: subprocess.Popen | None = None

    def start(self, timeout: float = 10.0) -> JackServer:
        cmd = ["jackd", "--no-realtime", "-n", self.name, "-d", "dummy", "-r", str(self.sample_rate),
               "-p", str(self.period), "-C", "2", "-P", "2"]
        self._process = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                         start_new_session=True)
        wait = subprocess.run(["jack_wait", "-s", self.name, "-w", "-t", str(int(timeout))],
                              capture_output=True, text=True, env=self.env())
        if wait.returncode != 0:
            self.stop()
            raise RuntimeError(f"jackd {self.name!r} did not start within {timeout} s")
        return self

    def stop(self) -> None:
        process, self._process = self._process, None
        if process is not None and process.poll() is None:
            process.terminate()
            try:
                process.wait(5)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()

    @property
    def running(self) -> bool:
        return self._process is not None and self._process.poll() is None

    def env(self) -> dict[str, str]:
        """Environment that points libjack (and so PortAudio) at this server, without autostart."""
        return {**os.environ, "JACK_DEFAULT_SERVER": self.name, "JACK_NO_START_SERVER": "1"}

    def activate(self) -> None:
        """Point this process's libjack at the server (before PortAudio scans devices)."""
        os.environ["JACK_DEFAULT_SERVER"] = self.name
        os.environ["JACK_NO_START_SERVER"] = "1"

    def __enter__(self) -> JackServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def connections(port: str) -> list[str]:
    """Ports connected to `port` (jack_lsp), for tests that check the wiring."""
    out = subprocess.run(["jack_lsp", "-c", port], capture_output=True, text=True).stdout.splitlines()
    return [line.strip() for line in out[1:] if line.startswith(" ")]


def capture_ports(client_prefix: str = "PortAudio") -> list[str]:
    """Input ports of PortAudio clients (`PortAudio:in_0`, `PortAudio-01:in_0`, ...)."""
    out = subprocess.run(["jack_lsp", "-t"], capture_output=True, text=True).stdout.splitlines()
    return [line for line in out if line.startswith(client_prefix) and ":in_" in line]


class JackPlayer:
    """Plays a mono signal into JACK input ports, recording the JACK frame time of sample 0.

    Knowing that frame time lets a benchmark say exactly when a click entered the capture device.
    """

    def __init__(self, signal: np.ndarray, name: str = "choreo-player", loops: int = 1) -> None:
        import jack  # JACK-Client: a dev/bench dependency, not needed by the show

        self._jack = jack
        self.client = jack.Client(name, no_start_server=True)
        self.sample_rate = self.client.samplerate
        self.signal = np.ascontiguousarray(signal, dtype=np.float32)
        self.port = self.client.outports.register("out")
        self.position = 0
        self.total = self.signal.size * loops  # samples to play (the signal repeats `loops` times)
        self.start_frame: int | None = None  # JACK frame time at which sample 0 was played
        self.done = threading.Event()
        self._armed = False
        self.client.set_process_callback(self._process)

    def _process(self, frames: int) -> None:
        buffer = self.port.get_array()
        if not self._armed:
            buffer[:] = 0.0
            return
        if self.start_frame is None:
            self.start_frame = self.client.last_frame_time
        filled = 0
        while filled < frames and self.position < self.total:
            at = self.position % self.signal.size
            chunk = self.signal[at:at + min(frames - filled, self.total - self.position)]
            buffer[filled:filled + chunk.size] = chunk
            filled += chunk.size
            self.position += chunk.size
        buffer[filled:] = 0.0
        if self.position >= self.total:
            self.done.set()

    def play(self, targets: list[str]) -> None:
        """Connect to `targets` first, then start: sample 0 reaches them all in the same period."""
        self.client.activate()
        for target in targets:
            self.client.connect(self.port, target)
        self._armed = True

    def close(self) -> None:
        self.client.deactivate()
        self.client.close()


def _play_main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="python -m realtime.jackd play",
                                     description="Play an audio file into JACK input ports.")
    parser.add_argument("file", type=Path)
    parser.add_argument("--to", action="append", required=True, help="JACK input port (repeatable)")
    parser.add_argument("--lead-in", type=float, default=0.0, help="seconds of silence first")
    args = parser.parse_args(argv)
    import soundfile as sf

    try:
        audio, rate = sf.read(str(args.file), dtype="float32", always_2d=True)
    except (sf.LibsndfileError, RuntimeError, OSError) as err:
        print(f"error: cannot read {args.file}: {err}", file=sys.stderr)
        return 2
    mono = audio.mean(axis=1)
    mono = np.concatenate([np.zeros(int(args.lead_in * rate), np.float32), mono])
    player = JackPlayer(mono)
    if player.sample_rate != rate:
        print(f"error: file is {rate} Hz but JACK runs at {player.sample_rate} Hz", file=sys.stderr)
        return 2
    player.play(args.to)
    player.done.wait(mono.size / rate + 10)
    time.sleep(0.05)
    print(player.start_frame, flush=True)
    player.close()
    return 0


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "play":
        raise SystemExit(_play_main(sys.argv[2:]))
    print("usage: python -m realtime.jackd play FILE --to PORT", file=sys.stderr)
    raise SystemExit(2)
