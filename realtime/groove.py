"""The built-in demo groove, synthesised at run time (Choreo ships no audio).

A dance-floor loop: kick on every beat, snare on 2 and 4, off-beat hats, a bass line and a chord
pad, with a two-bar break and a tempo change half-way, so the demo shows lock-on, keeping time
through a break, and following a new tempo. `DemoGroove` synthesises it a bar at a time as it is
read, so a demo of any length plays in constant memory.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import soundfile as sf

# A fixed level (not a peak normalisation, which would need the whole piece first): the drums
# and bass peak near 2, so the groove peaks near 0.5 and stays well clear of clipping.
GAIN = 0.25
ROOTS = np.array([55.0, 55.0, 65.41, 49.0])  # A, A, C, G: one chord per bar


def _envelope(phase: np.ndarray, decay: float) -> np.ndarray:
    return np.exp(-phase * decay)


class _Section:
    """`bars` bars of 4/4 at `bpm`, rendered in consecutive pieces; without drums it is the pad
    alone (a break). The kick's phase and the last noise sample carry over between pieces, so
    the pieces join as if rendered at once."""

    def __init__(self, bpm: float, bars: int, sample_rate: int, rng: np.random.Generator,
                 drums: bool = True) -> None:
        self.beat = 60.0 / bpm
        self.size = int(round(bars * 4 * self.beat * sample_rate))
        self.sample_rate = sample_rate
        self.rng = rng
        self.drums = drums
        self.done = 0
        self._kick_phase = 0.0  # running sum of the kick's frequency, modulo the sample rate
        self._last_noise = 0.0

    def render(self, count: int) -> np.ndarray:
        """The next `count` samples (fewer at the section's end)."""
        n = min(count, self.size - self.done)
        sr, beat = self.sample_rate, self.beat
        t = np.arange(self.done, self.done + n) / sr
        self.done += n
        in_beat = t % beat
        out = np.zeros(n)
        bar = 4 * beat
        root = ROOTS[(t // bar).astype(int) % ROOTS.size]
        if self.drums and n:
            phase = self._kick_phase + np.cumsum(50 + 90 * _envelope(in_beat, 40))
            self._kick_phase = float(phase[-1]) % sr
            out += 0.9 * np.sin(2 * np.pi * phase / sr) * _envelope(in_beat, 18)
            snare_on = ((t // beat).astype(int) % 2) == 1
            noise = self.rng.standard_normal(n)
            out += 0.35 * noise * _envelope(in_beat, 25) * snare_on
            hat_phase = (t + beat / 2) % beat
            out += 0.12 * np.diff(noise, prepend=self._last_noise) * _envelope(hat_phase, 90)
            self._last_noise = float(noise[-1])
            out += 0.25 * np.sign(np.sin(2 * np.pi * root * t)) * _envelope(t % (beat / 2), 12)
        out += 0.05 * sum(np.sin(2 * np.pi * root * 4 * ratio * t) for ratio in (1.0, 1.26, 1.5))
        return out


def groove_section(bpm: float, bars: int, sample_rate: int, rng: np.random.Generator,
                   drums: bool = True) -> np.ndarray:
    """`bars` bars of 4/4 at `bpm` in one array (unscaled, peaks near 2)."""
    section = _Section(bpm, bars, sample_rate, rng, drums)
    return section.render(section.size)


class DemoGroove:
    """The demo groove as a FileSource's sample stream: ~half at 124 BPM, a two-bar break, then
    128 BPM until `seconds`; mono float32, rendered a bar at a time as `read` asks for it."""

    def __init__(self, sample_rate: int = 44100, seconds: float = 60.0, seed: int = 0) -> None:
        self.name = "demo-groove"
        self.sample_rate = sample_rate
        self.frames = int(seconds * sample_rate)
        rng = np.random.default_rng(seed)
        first = _Section(124.0, max(1, int(seconds / 2 / (4 * 60 / 124))), sample_rate, rng)
        pause = _Section(124.0, 2, sample_rate, rng, drums=False)
        used = (first.size + pause.size) / sample_rate
        rest = _Section(128.0, max(1, int(np.ceil((seconds - used) / (4 * 60 / 128)))), sample_rate, rng)
        self._sections = [first, pause, rest]
        self._bar = int(4 * 60 / 128 * sample_rate)  # render about a bar at a time
        self._position = 0

    def read(self, count: int) -> np.ndarray:
        """The next `count` samples (fewer at the end, none after it)."""
        count = min(count, self.frames - self._position)
        pieces = []
        while count > 0 and self._sections:
            section = self._sections[0]
            piece = section.render(min(count, self._bar))
            if section.done == section.size:
                self._sections.pop(0)
            pieces.append(piece)
            count -= piece.size
            self._position += piece.size
        if not pieces:
            return np.zeros(0, np.float32)
        return (GAIN * np.concatenate(pieces)).astype(np.float32)

    def write_wav(self, path: str | Path | io.BytesIO, chunk: int = 1 << 16) -> None:
        """The rest of the groove into a float WAV, a chunk at a time (for muxing into a video)."""
        with sf.SoundFile(path, "w", samplerate=self.sample_rate, channels=1, format="WAV",
                          subtype="FLOAT") as out:
            while (samples := self.read(chunk)).size:
                out.write(samples)

    def close(self) -> None:
        self._sections.clear()


def demo_groove(sample_rate: int = 44100, seconds: float = 60.0, seed: int = 0) -> np.ndarray:
    """The whole demo groove in one array (for tests and benchmarks; the show streams it)."""
    groove = DemoGroove(sample_rate, seconds, seed)
    return groove.read(groove.frames)


def demo_groove_wav(sample_rate: int = 44100, seconds: float = 60.0, seed: int = 0) -> io.BytesIO:
    """The demo groove as an in-memory WAV file (for tests and benchmarks that want a file)."""
    buffer = io.BytesIO()
    DemoGroove(sample_rate, seconds, seed).write_wav(buffer)
    buffer.seek(0)
    buffer.name = "demo-groove.wav"
    return buffer


def main(argv: list[str] | None = None) -> int:
    """`python -m realtime.groove OUT.wav --seconds S`: the demo groove as a file (to listen to, or
    to measure a long replay with; written a chunk at a time)."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m realtime.groove", description=main.__doc__.splitlines()[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--sample-rate", type=int, default=44100)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    DemoGroove(args.sample_rate, args.seconds, args.seed).write_wav(args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
