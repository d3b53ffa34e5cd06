"""The built-in demo groove, synthesised at run time (Choreo ships no audio).

A dance-floor loop: kick on every beat, snare on 2 and 4, off-beat hats, a bass line and a chord
pad, with a two-bar break and a tempo change half-way, so the demo shows lock-on, keeping time
through a break, and following a new tempo.
"""

from __future__ import annotations

import io

import numpy as np
import soundfile as sf


def _envelope(phase: np.ndarray, decay: float) -> np.ndarray:
    return np.exp(-phase * decay)


def groove_section(bpm: float, bars: int, sample_rate: int, rng: np.random.Generator,
                   drums: bool = True) -> np.ndarray:
    """`bars` bars of 4/4 at `bpm`; without drums it is the pad alone (a break)."""
    beat = 60.0 / bpm
    n = int(round(bars * 4 * beat * sample_rate))
    t = np.arange(n) / sample_rate
    in_beat = t % beat
    out = np.zeros(n)
    if drums:
        kick_freq = 50 + 90 * _envelope(in_beat, 40)
        out += 0.9 * np.sin(2 * np.pi * np.cumsum(kick_freq) / sample_rate) * _envelope(in_beat, 18)
        beat_index = (t // beat).astype(int)
        snare_on = (beat_index % 2) == 1
        noise = rng.standard_normal(n)
        out += 0.35 * noise * _envelope(in_beat, 25) * snare_on
        hat_phase = (t + beat / 2) % beat
        out += 0.12 * np.diff(noise, prepend=0.0) * _envelope(hat_phase, 90)
    bar = 4 * beat
    roots = np.array([55.0, 55.0, 65.41, 49.0])  # A, A, C, G
    root = roots[(t // bar).astype(int) % roots.size]
    if drums:
        eighth = beat / 2
        out += 0.25 * np.sign(np.sin(2 * np.pi * root * t)) * _envelope(t % eighth, 12)
    pad = sum(np.sin(2 * np.pi * root * 4 * ratio * t) for ratio in (1.0, 1.26, 1.5))
    out += 0.05 * pad
    return out


def demo_groove(sample_rate: int = 44100, seconds: float = 60.0, seed: int = 0) -> np.ndarray:
    """Mono float32: ~half at 124 BPM, a two-bar break, then 128 BPM until `seconds`."""
    rng = np.random.default_rng(seed)
    first_bars = max(1, int(seconds / 2 / (4 * 60 / 124)))
    parts = [groove_section(124.0, first_bars, sample_rate, rng),
             groove_section(124.0, 2, sample_rate, rng, drums=False)]
    used = sum(p.size for p in parts) / sample_rate
    rest_bars = max(1, int(np.ceil((seconds - used) / (4 * 60 / 128))))
    parts.append(groove_section(128.0, rest_bars, sample_rate, rng))
    signal = np.concatenate(parts)[:int(seconds * sample_rate)]
    return (0.5 * signal / np.max(np.abs(signal))).astype(np.float32)


def demo_groove_wav(sample_rate: int = 44100, seconds: float = 60.0, seed: int = 0) -> io.BytesIO:
    """The demo groove as an in-memory WAV file, so it plays through the ordinary FileSource."""
    buffer = io.BytesIO()
    sf.write(buffer, demo_groove(sample_rate, seconds, seed), sample_rate, format="WAV", subtype="FLOAT")
    buffer.seek(0)
    buffer.name = "demo-groove.wav"
    return buffer
