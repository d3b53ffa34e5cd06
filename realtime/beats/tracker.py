"""Causal online beat tracker: aubio onset envelope -> running-autocorrelation tempo -> phase-locked beat grid.

Stages (each with ``process``/``reset``, usable on a live stream or a file alike):

* ``OnsetEnvelope``  aubio phase vocoder + mel filterbank, log-compressed spectral flux: one value per hop.
* ``TempoEstimator`` exponentially forgetting autocorrelation of the envelope, read through a comb at
  half-period steps (0.5 ... 4 periods) of each candidate, so a candidate must also be divisible in two:
  this rejects the 3:2 and 4:3 errors that a plain multiples-only comb makes on music with a dense
  eighth-note grid. Weighted by a wide log-Gaussian dance-tempo prior (the octave choice), with
  sub-state interpolation (no BPM bias) and hysteresis against octave flips.
* ``BeatTracker``    a beat grid that is predicted ahead of time and fires when the sample clock reaches the
  predicted beat; half a beat after each beat it re-estimates the phase from a comb over the last beats of
  the envelope and pulls the next beat towards it (a PLL), so it keeps time through breaks and fills beats
  the envelope misses. Confidence falls to 0 within about a second of silence and no beats fire then.
"""

from __future__ import annotations

from dataclasses import dataclass

import aubio
import numpy as np

REFERENCE_RATE = 44100
REFERENCE_HOP = 512  # 11.6 ms analysis hop at 44.1 kHz; scaled with the sample rate
LOW_BANDS = 6  # mel bands below ~300 Hz
MIN_BPM, MAX_BPM = 50.0, 210.0
TEETH = np.arange(1, 9) / 2.0  # comb teeth per tempo candidate: ACF at 0.5, 1, ..., 4 periods


@dataclass(frozen=True)
class BeatState:
    """The tracker's view after one analysis hop."""

    sample: int  # sample-clock position at the end of this hop
    beat: bool  # a beat fired in this hop
    beat_sample: int | None  # where the beat is, on the sample clock
    bpm: float
    confidence: float  # 0..1, drops to 0 in silence
    next_beat_sample: int  # predicted time of the next beat, sample clock
    phase: float  # 0..1 from the last beat to the next


def default_hop(sample_rate: int) -> int:
    """Power-of-two hop closest to 11.6 ms at this rate (256 at 22.05 kHz, 512 at 44.1/48 kHz)."""
    target = REFERENCE_HOP * sample_rate / REFERENCE_RATE
    return int(2 ** round(np.log2(target)))


class OnsetEnvelope:
    """Log-mel spectral flux from aubio's phase vocoder and filterbank; one float per hop of samples."""

    def __init__(self, sample_rate: int, hop: int, n_bands: int = 24, compression: float = 100.0) -> None:
        self.hop = hop
        self.window = 2 * hop
        self._pvoc = aubio.pvoc(self.window, hop)
        self._bank = aubio.filterbank(n_bands, self.window)
        self._bank.set_mel_coeffs(float(sample_rate), 40.0, min(16000.0, sample_rate / 2.0 - 100.0))
        self._compression = compression
        self.low_bands = LOW_BANDS
        self._previous = np.zeros(n_bands, np.float32)

    def process(self, hop_samples: np.ndarray) -> tuple[float, float]:
        """(all-band flux, low-band flux) of one hop (float32, exactly ``hop`` samples).

        The low bands (kick, bass) are returned apart because they mark beats rather than off-beats.
        """
        bands = np.log1p(self._compression * self._bank(self._pvoc(hop_samples)))
        rise = np.maximum(bands - self._previous, 0.0)
        self._previous = bands
        return float(rise.sum()), float(rise[: self.low_bands].sum())

    def reset(self) -> None:
        self._pvoc = aubio.pvoc(self.window, self.hop)
        self._previous[:] = 0.0


class TempoEstimator:
    """Beat period (in hops) from an exponentially forgetting autocorrelation of the onset envelope."""

    def __init__(self, frame_rate: float, memory_s: float = 4.0, prior_bpm: float = 130.0,
                 prior_octaves: float = 1.0, switch_margin: float = 1.15) -> None:
        self.frame_rate = frame_rate
        self._decay = float(np.exp(-1.0 / (memory_s * frame_rate)))
        self._switch_margin = switch_margin
        self.bpms = np.geomspace(MIN_BPM, MAX_BPM, int(np.log(MAX_BPM / MIN_BPM) / 0.005))
        periods = 60.0 * frame_rate / self.bpms
        self.max_lag = int(np.ceil(TEETH[-1] * periods.max())) + 2
        teeth = periods[:, None] * TEETH[None, :]
        self._lag_lo = np.floor(teeth).astype(np.intp)
        self._frac = (teeth - self._lag_lo).astype(np.float64)
        self._prior = np.exp(-0.5 * (np.log2(self.bpms / prior_bpm) / prior_octaves) ** 2)
        self._history = np.zeros(self.max_lag + 1)
        self._acf = np.zeros(self.max_lag + 2)
        self._lags = np.arange(self.max_lag + 1)
        self._head = 0
        self._mean = 0.0
        self._mean_decay = float(np.exp(-1.0 / frame_rate))  # 1 s running mean removal
        self._state: int | None = None
        self.period = 60.0 * frame_rate / prior_bpm
        self.strength = 0.0

    def push(self, value: float) -> None:
        """Add one envelope value (cheap: one vector multiply-add over the lags)."""
        self._mean = self._mean_decay * self._mean + (1.0 - self._mean_decay) * value
        centred = value - self._mean
        self._head = (self._head + 1) % self._history.size
        self._history[self._head] = centred
        past = self._history[(self._head - self._lags) % self._history.size]
        self._acf[: self.max_lag + 1] = self._decay * self._acf[: self.max_lag + 1] + centred * past

    def update(self) -> float:
        """Re-read the tempo from the autocorrelation; returns the period in hops."""
        acf = self._acf
        comb = (acf[self._lag_lo] * (1.0 - self._frac) + acf[self._lag_lo + 1] * self._frac).mean(axis=1)
        score = np.maximum(comb, 0.0) * self._prior
        best = int(np.argmax(score))
        if self._state is not None:
            lo, hi = max(self._state - 6, 0), min(self._state + 7, score.size)
            local = lo + int(np.argmax(score[lo:hi]))
            if score[best] < self._switch_margin * score[local]:
                best = local
        self._state = best
        offset = 0.0
        if 0 < best < score.size - 1:
            left, mid, right = score[best - 1], score[best], score[best + 1]
            curvature = left - 2.0 * mid + right
            if curvature < 0.0:
                offset = 0.5 * (left - right) / curvature
        log_step = np.log(self.bpms[1] / self.bpms[0])
        bpm = self.bpms[best] * np.exp(offset * log_step)
        self.period = 60.0 * self.frame_rate / bpm
        self.strength = float(np.clip(comb[best] / acf[0], 0.0, 1.0)) if acf[0] > 0 else 0.0
        return self.period

    def reset(self) -> None:
        self._history[:] = 0.0
        self._acf[:] = 0.0
        self._head = 0
        self._mean = 0.0
        self._state = None
        self.strength = 0.0


class BeatTracker:
    """Online beat tracker; feed any number of mono float32 samples at a time."""

    def __init__(self, sample_rate: int, hop: int | None = None, *, latency_hops: float = 1.0,
                 pll_gain: float = 0.6, lock_after_s: float = 1.5, silence_db: float = -65.0,
                 beats_in_phase_comb: int = 6, tempo_every: int = 4,
                 low_weight: float = 3.0) -> None:
        if sample_rate <= 0:
            raise ValueError(f"sample rate must be positive, got {sample_rate}")
        self.sample_rate = int(sample_rate)
        self.hop = int(hop) if hop else default_hop(self.sample_rate)
        self.frame_rate = self.sample_rate / self.hop
        self._latency = latency_hops * self.hop  # envelope peak lags the onset by this many samples
        self._pll_gain = pll_gain
        self._lock_after = int(lock_after_s * self.frame_rate)
        self._silence_power = 10.0 ** (silence_db / 10.0)
        self._power_decay = float(np.exp(-1.0 / (0.2 * self.frame_rate)))
        self._silence_hold = int(1.0 * self.frame_rate)  # hops of silence until confidence reaches 0
        self._comb_beats = beats_in_phase_comb
        self._comb_weights = 0.8 ** np.arange(beats_in_phase_comb)
        self._tempo_every = tempo_every
        self._low_weight = low_weight
        self.onsets = OnsetEnvelope(self.sample_rate, self.hop)
        self.tempo = TempoEstimator(self.frame_rate)
        self._envelope = np.zeros(int(8.0 * self.frame_rate) + 4)
        self._pending = np.zeros(self.hop, np.float32)
        self.reset()

    def reset(self) -> None:
        """Forget everything: the next ``process`` starts a new stream."""
        self.onsets.reset()
        self.tempo.reset()
        self._envelope[:] = 0.0
        self._filled = 0
        self._frames = 0
        self._clock: int | None = None
        self._power = 0.0
        self._silent_hops = self._silence_hold
        self._active_hops = 0
        self._locked = False
        self._last_beat = 0.0
        self._next_beat = 0.0
        self._corrected = True

    def process(self, samples: np.ndarray, start: int) -> list[BeatState]:
        """Analyse ``samples`` (mono, any length) whose first sample sits at ``start`` on the sample clock.

        Returns one ``BeatState`` per completed hop. A gap in the clock is filled with silence (a dropped
        block); a jump backwards, or a gap over 2 s, starts a new stream.
        """
        samples = np.asarray(samples, dtype=np.float32).reshape(-1)
        if self._clock is None:
            self._clock = int(start)
        expected = self._clock + self._filled
        if start != expected:
            gap = start - expected
            if 0 < gap <= 2 * self.sample_rate:
                samples = np.concatenate([np.zeros(gap, np.float32), samples])
            else:
                self.reset()
                self._clock = int(start)
        states: list[BeatState] = []
        position = 0
        while position < samples.size:
            take = min(self.hop - self._filled, samples.size - position)
            self._pending[self._filled:self._filled + take] = samples[position:position + take]
            self._filled += take
            position += take
            if self._filled == self.hop:
                self._filled = 0
                self._clock += self.hop
                states.append(self._step(self._pending))
        return states

    def _step(self, hop_samples: np.ndarray) -> BeatState:
        np.nan_to_num(hop_samples, copy=False, nan=0.0, posinf=1.0, neginf=-1.0)
        np.clip(hop_samples, -1.0, 1.0, out=hop_samples)
        now = self._clock
        power = float(np.dot(hop_samples, hop_samples)) / self.hop
        self._power = self._power_decay * self._power + (1.0 - self._power_decay) * power
        if self._power > self._silence_power:
            self._silent_hops = 0
            self._active_hops += 1
        else:
            self._silent_hops += 1
        flux, low_flux = self.onsets.process(hop_samples)
        self._envelope[self._frames % self._envelope.size] = flux + self._low_weight * low_flux
        self._frames += 1
        self.tempo.push(flux)
        if self._frames % self._tempo_every == 0:
            self.tempo.update()
        period = self.tempo.period * self.hop  # samples
        activity = max(0.0, 1.0 - self._silent_hops / self._silence_hold)

        if not self._locked and activity > 0.0 and self._active_hops >= self._lock_after:
            self.tempo.update()
            period = self.tempo.period * self.hop
            beat = self._grid_beat_near(now - period / 2.0, period)
            self._last_beat = beat
            self._next_beat = beat + period
            while self._next_beat <= now - self.hop:
                self._next_beat += period
            self._locked = True
            self._corrected = True

        fired = False
        beat_sample: int | None = None
        if self._locked:
            if not self._corrected and now >= self._last_beat + 0.5 * period + self._latency:
                found = self._grid_beat_near(self._last_beat, period)
                error = found - self._last_beat
                self._next_beat = self._last_beat + period + self._pll_gain * error
                self._corrected = True
            if self._next_beat <= now:
                if activity > 0.0:
                    fired = True
                    beat_sample = int(round(self._next_beat))
                self._last_beat = self._next_beat
                self._next_beat = self._last_beat + period
                self._corrected = False
            if activity == 0.0 and self._silent_hops > 4 * self._silence_hold:
                self._locked = False
                self._active_hops = 0
        confidence = activity * self.tempo.strength if self._locked else 0.0
        span = max(self._next_beat - self._last_beat, 1.0)
        phase = float(np.clip((now - self._last_beat) / span, 0.0, 1.0)) if self._locked else 0.0
        return BeatState(
            sample=now,
            beat=fired,
            beat_sample=beat_sample,
            bpm=60.0 * self.sample_rate / period,
            confidence=float(np.clip(confidence, 0.0, 1.0)),
            next_beat_sample=int(round(self._next_beat)) if self._locked else now + int(period),
            phase=phase,
        )

    def _grid_beat_near(self, guess: float, period: float) -> float:
        """The beat position within half a period of ``guess`` that best fits the past envelope.

        Scores every candidate position by a decaying comb over the envelope at 0, 1, 2, ... periods
        earlier, so a single missing or extra onset cannot move the grid.
        """
        period_hops = period / self.hop
        # envelope frame f covers samples ending at (f + 1) * hop; its peak marks an onset ``latency`` earlier
        guess_frame = (guess + self._latency) / self.hop - 1.0 - self._clock_origin_frames()
        half = int(np.ceil(period_hops / 2.0))
        offsets = np.arange(-half, half + 1)
        teeth = guess_frame + offsets[:, None] - period_hops * np.arange(self._comb_beats)[None, :]
        frames = np.rint(teeth).astype(np.intp)
        valid = (frames >= max(self._frames - self._envelope.size, 0)) & (frames < self._frames)
        values = np.where(valid, self._smoothed(frames), 0.0)
        score = values @ self._comb_weights
        best = int(np.argmax(score))
        return guess + offsets[best] * self.hop

    def _smoothed(self, frames: np.ndarray) -> np.ndarray:
        size = self._envelope.size
        env = self._envelope
        return 0.5 * env[frames % size] + 0.25 * (env[(frames - 1) % size] + env[(frames + 1) % size])

    def _clock_origin_frames(self) -> float:
        """Frame index offset: envelope frame 0 ended at sample ``origin + hop``."""
        return (self._clock - self._frames * self.hop) / self.hop
