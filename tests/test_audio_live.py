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


def align_periods(captured: np.ndarray, signal: np.ndarray, period: int) -> np.ndarray:
    """For each `period`-sample chunk of `captured` (from the signal's first sample on), the index
    of the identical chunk of `signal`, or -1 if it is not an exact copy of any."""
    chunks = {signal[i:i + period].tobytes(): i // period for i in range(0, signal.size - period + 1, period)}
    return np.array([chunks.get(captured[i:i + period].tobytes(), -1)
                     for i in range(0, captured.size - period + 1, period)])


def test_click_track_arrives_in_order_bit_exact_and_is_tracked(live_source, jack_server, tmp_path: Path) -> None:
    """Played from a second process into the capture port: every JACK period arrives bit-exact and in
    order; a period the JACK graph drops or repeats (a late client, on a loaded machine) must be
    counted as an xrun; the live mel equals the file path's; the tracker finds 120 BPM and the clicks."""
    from realtime.beats.tracker import BeatTracker

    source, port = live_source
    period = jack_server.period
    signal, onsets = click_track(12.0)
    path = tmp_path / "clicks.wav"
    sf.write(str(path), signal, RATE, subtype="FLOAT")
    xruns_before = source.health.xruns
    blocks = capture_while_playing(source, path, port)
    # On the sample clock, blocks are contiguous and in order.
    assert all(a.end == b.start for a, b in zip(blocks, blocks[1:]))
    assert source.health.overflows == 0
    captured = np.concatenate([b.samples for b in blocks])
    first = int(np.flatnonzero(captured)[0])
    arrived = captured[first:first + signal.size + 64 * period]
    index = align_periods(arrived, signal, period)
    index = index[: np.flatnonzero(index >= 0)[-1] + 1]  # up to the last period of the song
    silent = np.array([not arrived[i * period:(i + 1) * period].any() for i in range(index.size)])
    assert np.all((index >= 0) | silent), "a period arrived altered"
    played = index[~silent]  # a period the graph left silent is a drop, counted below
    steps = np.diff(played)
    # Dropped (step > 1), repeated (step 0) or silenced periods.
    glitches = int(np.count_nonzero(steps != 1) + np.count_nonzero(silent))
    assert np.all(steps >= 0), "periods arrived out of order"
    assert glitches <= source.health.xruns - xruns_before, "audio was lost without an xrun being counted"
    bad = np.flatnonzero((np.diff(index) != 1) | silent[1:] | (index[1:] < 0))
    clean = int(bad[0] + 1) if bad.size else index.size  # periods before the first glitch

    # The live mel frames (fed in the device's block sizes) equal the file path's, up to any glitch.
    mel = StreamingMel(MelConfig(RATE))
    offset = blocks[0].start + first
    live_frames = []
    for block in blocks:
        lo, hi = max(block.start, offset), min(block.end, offset + signal.size)
        if hi > lo:
            live_frames.append(mel.process(block.samples[lo - block.start:hi - block.start]))
    live_frames = np.concatenate(live_frames)
    usable = MelConfig(RATE).frames_in(clean * period)
    np.testing.assert_allclose(live_frames[:usable], mel_frames(signal, RATE)[:usable], atol=1e-5)
    if not glitches:
        assert live_frames.shape == mel_frames(signal, RATE).shape

    # The tracker, fed the live blocks on the sample clock, finds the tempo and fires on the clicks
    # (beat positions mapped back to the song through the period alignment, so drops do not count).
    tracker = BeatTracker(RATE)
    states = [s for b in blocks for s in tracker.process(b.samples, b.start)]
    # Both levels fit an unaccented click track, and which one the tracker holds depends on where
    # in its hop grid the stream starts (8 of 60 start offsets end at 60 BPM offline, no period
    # lost; a lost period can flip it too: docs/beats.md, known weak spots): 120 or 60, nothing else.
    levels = (BPM, BPM / 2)
    tempo = min(levels, key=lambda level: abs(states[-1].bpm - level))
    assert abs(states[-1].bpm - tempo) / tempo <= 0.01, (states[-1].bpm, glitches)
    fired = np.array([s.beat_sample for s in states if s.beat], dtype=np.int64) - offset
    fired = fired[(fired >= 0) & (fired < index.size * period)]
    fired = fired[index[fired // period] >= 0]
    in_song = index[fired // period] * period + fired % period
    # After lock-on (5 s, and two beats after the tracker last held another level: the first beat
    # after a flip to half time still fires on the old grid, 50 ms early offline), and while clicks
    # play (through a break the grid keeps going, by design).
    other_level = [s.sample - offset for s in states
                   if s.sample - offset < onsets[-1] and abs(s.bpm - tempo) / tempo > 0.05]
    settled = max([5 * RATE] + [sample + 2 * RATE * 60 / tempo for sample in other_level])
    late = in_song[(in_song > settled) & (in_song < onsets[-1] + RATE * 30 / BPM)]
    assert late.size >= 8 * tempo / BPM
    errors_ms = np.min(np.abs(late[:, None] - onsets[None, :]), axis=1) / RATE * 1000
    # Each lost period shifts the capture clock against the song by one period until the beat grid
    # re-locks: a clean take (the normal case) is held to 50 ms exactly.
    assert np.max(errors_ms) <= 50.0 + glitches * period / RATE * 1000


def test_unknown_device_is_a_clear_error(jack_server) -> None:
    with pytest.raises(AudioInputError, match="no capture device named 'no-such-card'"):
        LiveSource(device="no-such-card")
    with pytest.raises(AudioInputError, match="index 99"):
        LiveSource(device=99)
