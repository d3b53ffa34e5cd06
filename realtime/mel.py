"""Causal log-mel features: one 80-bin frame per video frame.

The same `StreamingMel` serves training (a whole file in one call) and the live show (blocks of any
size), so the model sees identical features in both. Frame k covers the window that ends at the hop
boundary floor((k + 1) * sr / fps): it uses no sample from the future, and hops may be fractional
(22.05 kHz at 60 fps) without drifting from the video clock.

Implementation choice (measured in `python -m realtime.bench`): the FFT is numpy's, vectorised over
all frames a block completes; the mel filterbank coefficients come from aubio's `filterbank`. aubio's
phase vocoder needs a fixed integer hop, which fractional hops and the exact streaming/file equality
rule out.
"""

from __future__ import annotations

from dataclasses import dataclass

import aubio
import numpy as np

REFERENCE_RATE = 22050
REFERENCE_WINDOW = 1024


@dataclass(frozen=True)
class MelConfig:
    """Everything that defines a mel frame; shipped models record it and check it on load."""

    sample_rate: int
    fps: int = 25
    n_mels: int = 80
    fmin: float = 0.0
    fmax: float = 8000.0
    log_floor: float = 1e-6

    def __post_init__(self) -> None:
        if self.sample_rate < 8000:
            raise ValueError(f"sample rate {self.sample_rate} Hz is too low (need >= 8000 Hz)")
        if not 1 <= self.fps <= 240:
            raise ValueError(f"fps {self.fps} is outside 1..240")
        if self.fmax > self.sample_rate / 2:
            object.__setattr__(self, "fmax", self.sample_rate / 2)

    @property
    def window(self) -> int:
        """Window length in samples: 1024 at 22.05 kHz, the same duration at other rates."""
        return int(round(REFERENCE_WINDOW * self.sample_rate / REFERENCE_RATE))

    @property
    def fft_size(self) -> int:
        """Smallest 2^a 3^b >= window: the window is zero-padded to a size pocketfft does fast
        (48 kHz's 2229-sample window is 3 x 743, and a large prime factor makes the FFT slow)."""
        best = 1 << (self.window - 1).bit_length()
        threes = 1
        while threes < best:
            size = threes << max(0, (self.window - 1) // threes).bit_length()
            best = min(best, size)
            threes *= 3
        return best

    def boundary(self, frame: int) -> int:
        """Sample index (exclusive) at which frame `frame` ends."""
        return (frame + 1) * self.sample_rate // self.fps

    def frames_in(self, n_samples: int) -> int:
        """How many complete frames `n_samples` samples hold."""
        return n_samples * self.fps // self.sample_rate

    def describe(self) -> dict:
        """Parameters a model's metadata must match (sample rate excluded: features are rate-scaled)."""
        return {"fps": self.fps, "n_mels": self.n_mels, "fmin": self.fmin, "fmax": self.fmax,
                "window_s": REFERENCE_WINDOW / REFERENCE_RATE, "log_floor": self.log_floor,
                "causal": True}


class StreamingMel:
    """Turns a stream of mono samples into causal log-mel frames, one per video frame."""

    # frames per FFT call when a block completes many: few enough to stay in cache (256 frames at
    # 44.1 kHz are 4 MB of windows, which cost several times more per frame while other processes
    # shared the cache; on an idle machine 16 and 256 replay equally fast)
    FRAMES_PER_BATCH = 16

    def __init__(self, config: MelConfig) -> None:
        self.config = config
        win = config.window
        bank = aubio.filterbank(config.n_mels, config.fft_size)
        bank.set_mel_coeffs(float(config.sample_rate), float(config.fmin), float(config.fmax))
        self._hann = np.hanning(win + 1)[:-1]
        # Band energy grows with window energy and with bins per band; scale both to the 22.05 kHz
        # reference so one model hears the same features at 44.1 or 48 kHz as in training.
        ref_hann = np.hanning(REFERENCE_WINDOW + 1)[:-1]
        scale = (ref_hann @ ref_hann * REFERENCE_WINDOW) / (self._hann @ self._hann * config.fft_size)
        basis = np.asarray(bank.get_coeffs(), dtype=np.float64).T * scale
        # the bins above fmax weigh nothing: leave them out of the power and the product
        self._bins = int(np.flatnonzero(basis.any(axis=1))[-1]) + 1
        self._mel_basis = np.ascontiguousarray(basis[:self._bins])
        self._fft_size = config.fft_size  # properties of the config, computed once
        self._offsets = np.arange(win)[None, :]
        self._history = np.zeros(win, dtype=np.float64)
        self.reset()

    def reset(self) -> None:
        """Forget all audio: the next sample is sample 0 of a new stream."""
        self._history[:] = 0.0
        self._received = 0
        self._next_frame = 0

    @property
    def frames_emitted(self) -> int:
        return self._next_frame

    @property
    def samples_to_next_frame(self) -> int:
        """Samples still missing before the next frame completes: a source can hold audio back
        until then, so the engine wakes once per video frame instead of once per device block."""
        return self.config.boundary(self._next_frame) - self._received

    def process(self, samples: np.ndarray) -> np.ndarray:
        """Consume a block of samples; return the frames it completes, float32 [n, n_mels]."""
        cfg = self.config
        block = np.asarray(samples, dtype=np.float64).reshape(-1)
        win = self._history.size
        total = self._received + block.size
        n_new = cfg.frames_in(total) - self._next_frame
        if n_new <= 0:
            self._remember(block)
            return np.empty((0, cfg.n_mels), dtype=np.float32)
        # Audio from `base` (= received - win) on: the kept history followed by this block.
        buffer = np.concatenate((self._history, block))
        base = self._received - win
        first = self._next_frame
        out = np.empty((n_new, cfg.n_mels), dtype=np.float32)
        for chunk in range(0, n_new, self.FRAMES_PER_BATCH):
            ks = np.arange(first + chunk, first + min(n_new, chunk + self.FRAMES_PER_BATCH))
            starts = (ks + 1) * cfg.sample_rate // cfg.fps - win - base
            frames = buffer[starts[:, None] + self._offsets]
            spectrum = np.fft.rfft(frames * self._hann, n=self._fft_size, axis=1)[:, :self._bins]
            power = spectrum.real**2 + spectrum.imag**2
            out[chunk:chunk + ks.size] = np.log(power @ self._mel_basis + cfg.log_floor)
        self._next_frame += n_new
        self._remember(block)
        return out

    def _remember(self, block: np.ndarray) -> None:
        """Keep the last `window` samples for frames that straddle the next block."""
        win, n = self._history.size, block.size
        if n >= win:
            self._history[:] = block[-win:]
        elif n:
            self._history[:win - n] = self._history[n:]
            self._history[win - n:] = block
        self._received += n


def mel_frames(signal: np.ndarray, sample_rate: int, fps: int = 25) -> np.ndarray:
    """Log-mel frames of a whole signal, float32 [floor(len * fps / sr), 80]: the training features."""
    return StreamingMel(MelConfig(sample_rate=sample_rate, fps=fps)).process(signal)
