"""`--record` carries the sound the show danced to: the demo groove, and a live show's captured audio
(played into the JACK dummy device from a second process), read back with the bundled ffmpeg."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import imageio_ffmpeg
import numpy as np
import pytest
import soundfile as sf

from realtime.audio import AudioBlock
from realtime.groove import demo_groove
from realtime.recorder import AudioCapture

REPO = Path(__file__).resolve().parents[1]
APP = REPO / "app.py"
FFMPEG = imageio_ffmpeg.get_ffmpeg_exe()
RATE = 48000


def probe(path: Path) -> str:
    """ffmpeg's description of a media file (it exits 1 without an output; the text is on stderr)."""
    return subprocess.run([FFMPEG, "-hide_banner", "-i", str(path)], capture_output=True, text=True).stderr


def media_seconds(info: str) -> float:
    hours, minutes, seconds = re.search(r"Duration: (\d+):(\d+):([\d.]+)", info).groups()
    return int(hours) * 3600 + int(minutes) * 60 + float(seconds)


def decoded_audio(path: Path, rate: int) -> np.ndarray:
    raw = subprocess.run([FFMPEG, "-v", "error", "-i", str(path), "-map", "0:a:0", "-ac", "1",
                          "-ar", str(rate), "-f", "f32le", "-"], capture_output=True, check=True).stdout
    return np.frombuffer(raw, np.float32)


def test_capture_places_blocks_on_the_sample_clock_with_silence_in_gaps(tmp_path: Path) -> None:
    capture = AudioCapture(tmp_path / "heard.wav", RATE)
    capture.process(AudioBlock(np.full(1000, 0.5, np.float32), 5000, RATE))  # the clock's origin
    capture.process(AudioBlock(np.full(500, -0.25, np.float32), 7000, RATE))  # 1000 samples lost
    capture.process(AudioBlock(np.full(100, 3.0, np.float32), 7500, RATE))  # clipped, not wrapped
    capture.reset()  # a new take: appended after what is there
    capture.process(AudioBlock(np.full(50, 0.125, np.float32), 90_000, RATE))
    data, rate = sf.read(capture.close(), dtype="float32")
    assert rate == RATE and data.size == 2650 and capture.dropped == 0
    assert np.allclose(data[:1000], 0.5, atol=1e-4) and not data[1000:2000].any()
    assert np.allclose(data[2000:2500], -0.25, atol=1e-4) and np.allclose(data[2500:2600], 1.0, atol=1e-4)
    assert np.allclose(data[2600:], 0.125, atol=1e-4)


def test_demo_video_carries_the_groove(tmp_path: Path) -> None:
    video = tmp_path / "demo.mp4"
    done = subprocess.run([sys.executable, str(APP), "--input", "demo", "--duration", "6", "--headless",
                           "--record", str(video), "--osc", "none", "--control-port", "0"],
                          capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    info = probe(video)
    assert re.search(r"Stream #0:\d.*: Audio: aac", info), info
    assert abs(media_seconds(info) - 6.0) < 0.2
    heard = decoded_audio(video, 44100)
    groove = demo_groove(44100, 6.0, 0)
    n = min(heard.size, groove.size)
    # the same signal, at most a few ms apart (AAC's priming), whatever the codec changed
    spectrum = np.fft.rfft(heard[:n], 2 * n) * np.conj(np.fft.rfft(groove[:n], 2 * n))
    xcorr = np.fft.irfft(spectrum)
    lag = int(np.argmax(np.abs(xcorr)))
    lag = lag if lag < n else lag - 2 * n
    assert abs(lag) < 0.005 * 44100
    assert xcorr.max() / np.sqrt(np.dot(heard[:n], heard[:n]) * np.dot(groove[:n], groove[:n])) > 0.95


def click_track(seconds: float, bpm: float = 120.0) -> tuple[np.ndarray, np.ndarray]:
    """Loud 1.5 kHz clicks on every beat over quiet noise, with their onsets (samples)."""
    signal = (0.01 * np.random.default_rng(3).standard_normal(int(seconds * RATE))).astype(np.float32)
    onsets = np.arange(RATE // 2, signal.size - RATE // 2, int(60 / bpm * RATE))
    burst = np.sin(2 * np.pi * 1500 * np.arange(1200) / RATE) * np.exp(-np.arange(1200) / 200)
    for onset in onsets:
        signal[onset:onset + burst.size] += 0.8 * burst.astype(np.float32)
    return signal, onsets


def test_live_recording_carries_the_captured_audio(jack_server, tmp_path: Path) -> None:
    from realtime.jackd import capture_ports

    signal_, onsets = click_track(8.0)
    clicks = tmp_path / "clicks.wav"
    sf.write(clicks, signal_, RATE)
    video = tmp_path / "live.mp4"
    before = set(capture_ports())
    show = subprocess.Popen([sys.executable, str(APP), "--input", "live", "--device", "system",
                             "--sample-rate", str(RATE), "--headless", "--record", str(video),
                             "--osc", "none", "--control-port", "0"],
                            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=os.environ.copy())
    try:
        deadline = time.monotonic() + 30
        while not (ports := [p for p in capture_ports() if p not in before]):
            assert time.monotonic() < deadline and show.poll() is None, "the show never opened its capture port"
            time.sleep(0.2)
        player = subprocess.run([sys.executable, "-m", "realtime.jackd", "play", str(clicks), "--to", ports[0]],
                                capture_output=True, text=True, timeout=60)
        assert player.returncode == 0, player.stderr
        time.sleep(0.5)
    finally:
        show.send_signal(signal.SIGINT)
        stdout, stderr = show.communicate(timeout=180)
    assert show.returncode == 130, stderr  # stopped by Ctrl-C, outputs finished
    info = probe(video)
    assert re.search(r"Stream #0:\d.*: Audio: aac", info), info
    heard = decoded_audio(video, RATE)
    assert abs(heard.size / RATE - media_seconds(info)) < 0.2  # the sound lasts as long as the dance
    # the clicks are in it, one beat (0.5 s) apart: find each click's first loud sample
    loud = np.flatnonzero(np.abs(heard) > 0.3)
    found = loud[np.concatenate(([True], np.diff(loud) > RATE // 10))]
    assert len(found) >= 0.8 * len(onsets), (len(found), len(onsets))
    gaps = np.diff(found) / (RATE / 2)  # in beats; a period the dummy device lost shifts by < 6 ms
    assert np.all(np.abs(gaps - np.round(gaps)) < 0.05) and np.all(np.round(gaps) >= 1)
