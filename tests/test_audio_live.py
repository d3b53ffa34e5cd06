"""Live capture through a real PortAudio device: the JACK dummy backend, fed from a second process."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf

from realtime.audio import AudioInputError, LiveSource, list_devices
from realtime.jackd import capture_ports
from realtime.mel import MelConfig, StreamingMel, mel_frames

RATE = 48000
BPM = 120.0


def click_track(seconds: float, bpm: float = BPM, rate: int = RATE) -> tuple[np.ndarray, np.ndarray]:
    """Clicks (decaying 1.5 kHz bursts) on every beat over quiet noise; sample 0 is non-zero."""
    rng = np.random.default_rng(7)
    signal = (0.01 * rng.standard_normal(int(seconds * rate))).astype(np.float32)
    signal[0] = 0.5
    period = 60.0 / bpm * rate
    onsets = np.arange(0, signal.size - 2000, period).astype(int)
    burst = (np.sin(2 * np.pi * 1500 * np.arange(1200) / rate) * np.exp(-np.arange(1200) / 200)).astype(np.float32)
    for onset in onsets:
        signal[onset:onset + burst.size] += 0.6 * burst
    return signal, onsets


def capture_while_playing(source: LiveSource, path: Path, port: str) -> list:
    player = subprocess.Popen([sys.executable, "-m", "realtime.jackd", "play", str(path), "--to", port],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    blocks = []
    while player.poll() is None:
        if (block := source.read(0.05)) is not None:
            blocks.append(block)
    end = time.monotonic() + 0.3
    while time.monotonic() < end:
        if (block := source.read(0.05)) is not None:
            blocks.append(block)
    assert player.returncode == 0, player.stderr.read()
    return blocks


@pytest.fixture()
def live_source(jack_server):
    devices = [d for d in list_devices() if d["hostapi"].startswith("JACK")]
    if not devices:
        pytest.skip("PortAudio sees no JACK device")
    before = set(capture_ports())
    source = LiveSource(device="system", sample_rate=RATE, block_size=256)
    ports = [p for p in capture_ports() if p not in before]
    assert len(ports) == source.channels
    yield source, ports[0]
    source.close()


def test_click_track_arrives_complete_in_order_and_is_tracked(live_source, tmp_path: Path) -> None:
    from realtime.beats.tracker import BeatTracker

    source, port = live_source
    signal, onsets = click_track(12.0)
    path = tmp_path / "clicks.wav"
    sf.write(str(path), signal, RATE, subtype="FLOAT")
    # A JACK cycle that a client misses under heavy machine load loses audio; PortAudio then flags
    # an xrun. Such losses must be counted; a clean take must be bit-exact. Up to 4 takes.
    for _take in range(4):
        while source.read(0.01) is not None:  # discard what came before the player
            pass
        xruns_before = source.health.xruns
        blocks = capture_while_playing(source, path, port)
        # On the sample clock, blocks are contiguous and in order.
        assert all(a.end == b.start for a, b in zip(blocks, blocks[1:]))
        captured = np.concatenate([b.samples for b in blocks])
        first = int(np.flatnonzero(captured)[0])
        arrived = captured[first:first + signal.size]
        complete = arrived.size == signal.size and np.array_equal(arrived, signal)
        if complete:
            break
        assert source.health.xruns > xruns_before, "audio was lost without an xrun being counted"
    # Complete and bit-exact: JACK carries float32 untouched.
    np.testing.assert_array_equal(arrived, signal)
    assert source.health.overflows == 0

    # The live mel frames (fed in the device's block sizes) equal the file path's.
    mel = StreamingMel(MelConfig(RATE))
    offset = blocks[0].start + first
    live_frames = []
    for block in blocks:
        lo = max(block.start, offset)
        hi = min(block.end, offset + signal.size)
        if hi > lo:
            live_frames.append(mel.process(block.samples[lo - block.start:hi - block.start]))
    np.testing.assert_allclose(np.concatenate(live_frames), mel_frames(signal, RATE), atol=1e-5)

    # The tracker, fed the live blocks on the sample clock, finds the tempo and fires on the clicks.
    tracker = BeatTracker(RATE)
    states = [s for b in blocks for s in tracker.process(b.samples, b.start)]
    assert abs(states[-1].bpm - BPM) / BPM <= 0.01
    click_samples = offset + onsets
    fired = np.array([s.beat_sample for s in states if s.beat], dtype=float)
    # After lock-on, and while clicks play (through a break the grid keeps going, by design).
    late = fired[(fired > offset + 5 * RATE) & (fired < click_samples[-1] + RATE * 30 / BPM)]
    assert late.size >= 8
    errors_ms = np.min(np.abs(late[:, None] - click_samples[None, :]), axis=1) / RATE * 1000
    assert np.max(errors_ms) <= 50.0


def test_unknown_device_is_a_clear_error(jack_server) -> None:
    with pytest.raises(AudioInputError, match="no capture device named 'no-such-card'"):
        LiveSource(device="no-such-card")
    with pytest.raises(AudioInputError, match="index 99"):
        LiveSource(device=99)
