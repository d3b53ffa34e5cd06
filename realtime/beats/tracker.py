"""Causal online beat tracker: aubio onset envelope -> running-autocorrelation tempo -> phase-locked grid.

Stages (each with ``process``/``reset``, usable on a live stream or a file alike):

* ``OnsetEnvelope``  aubio phase vocoder + mel filterbank, log-compressed spectral flux: one value per hop.
* ``TempoEstimator`` exponentially forgetting autocorrelation of the envelope, read through a comb at
  half-period steps (0.5 ... 4 periods) of each candidate, so a candidate must also be divisible in two:
  this rejects the 3:2 and 4:3 errors that a plain multiples-only comb makes on music with a dense
  eighth-note grid. Weighted by a wide log-Gaussian dance-tempo prior (the octave choice), with
  sub-state interpolation (no BPM bias) and hysteresis against octave flips.
* ``BeatTracker``    a beat grid that is predicted ahead of time and fires when the sample clock reaches the
  predicted beat; half a beat after each beat it re-estimates the phase from a comb over the last 16 beats
  of the envelope (low bands counted twice) and pulls the next beat towards it (a PLL). A different phase
  (e.g. the off-beat) must fit 1.3x better to take over. So it keeps time through breaks and fills beats
  the envelope misses. Confidence falls to 0 within about a second of silence and no beats fire then.

Causal: a beat is reported in the hop that contains its predicted time (at most one hop late), with that
time on the sample clock. The hop is 11.6 ms at every sample rate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import aubio
import numpy as np

REFERENCE_RATE = 44100
REFERENCE_HOP = 512  # 11.6 ms analysis hop at 44.1 kHz; scaled with the sample rate
LOW_BANDS = 6  # mel bands below ~300 Hz
MIN_BPM, MAX_BPM = 50.0, 210.0
TEMPO_STEP = 0.01  # tempo candidates 1 % apart; the peak is interpolated between them
TEETH = np.arange(1, 9) / 2.0  # comb teeth per tempo candidate: ACF at 0.5, 1, ..., 4 periods
# The half-period teeth only count half: they reward a beat that divides in two (most music) without
# making a sparse pulse (clicks, a lone kick) lose to its own half tempo.
_TOOTH_SHARE = np.where(TEETH % 1.0 == 0.0, 1.0, 0.5)
TOOTH_WEIGHTS = _TOOTH_SHARE / _TOOTH_SHARE.sum()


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
    """The hop of 11.6 ms at this rate (256 at 22.05 kHz, 512 at 44.1, 557 at 48 kHz).

    The same hop duration at every rate keeps the analysis (and so the beats) the same at every rate.
    """
    return max(16, round(REFERENCE_HOP * sample_rate / REFERENCE_RATE))


def analysis_window(hop: int) -> int:
    """FFT window for a hop: the power of two nearest two hops (aubio's FFT takes only powers of two)."""
    return int(2 ** round(np.log2(2 * hop)))


class OnsetEnvelope:
    """Log-mel spectral flux from aubio's phase vocoder and filterbank; one float per hop of samples."""

    def __init__(self, sample_rate: int, hop: int, n_bands: int = 24, compression: float = 100.0) -> None:
        self.hop = hop
        self.window = analysis_window(hop)
        self._pvoc = aubio.pvoc(self.window, hop)
        bank = aubio.filterbank(n_bands, self.window)
        bank.set_mel_coeffs(float(sample_rate), 40.0, min(16000.0, sample_rate / 2.0 - 100.0))
        # aubio's mel triangles, applied with numpy's matrix product (4x cheaper per hop than bank(spectrum))
        self._mel = np.ascontiguousarray(bank.get_coeffs(), dtype=np.float32)
        self._compression = compression
        self.low_bands = LOW_BANDS
        self._previous = np.zeros(n_bands, np.float32)

    def process(self, hop_samples: np.ndarray) -> tuple[float, float]:
        """(all-band flux, low-band flux) of one hop (float32, exactly ``hop`` samples).

        The low bands (kick, bass) are returned apart because they mark beats rather than off-beats.
        """
        bands = np.log1p(self._compression * (self._mel @ self._pvoc(hop_samples).norm))
        rise = np.maximum(bands - self._previous, 0.0)
        self._previous = bands
        return float(rise.sum()), float(rise[: self.low_bands].sum())

    def reset(self) -> None:
        self._pvoc = aubio.pvoc(self.window, self.hop)
        self._previous[:] = 0.0


class TempoEstimator:
    """Beat period (in hops) from an exponentially forgetting autocorrelation of the onset envelope."""

    def __init__(self, frame_rate: float, memory_s: float = 4.0, prior_bpm: float = 130.0,
                 prior_octaves: float = 1.0, switch_margin: float = 1.6) -> None:
        self.frame_rate = frame_rate
        self._decay = float(np.exp(-1.0 / (memory_s * frame_rate)))
        self._mean_decay = float(np.exp(-1.0 / frame_rate))  # 1 s running mean, removed before the ACF
        self._switch_margin = switch_margin
        self.bpms = np.geomspace(MIN_BPM, MAX_BPM, int(np.log(MAX_BPM / MIN_BPM) / TEMPO_STEP) + 1)
        self._log_step = float(np.log(self.bpms[1] / self.bpms[0]))
        self._hold = int(np.ceil(0.03 / TEMPO_STEP))  # follow the local peak within +-3 %
        periods = 60.0 * frame_rate / self.bpms
        self.max_lag = int(np.ceil(TEETH[-1] * periods.max())) + 2
        teeth = periods[:, None] * TEETH[None, :]
        lower = np.floor(teeth).astype(np.intp)
        upper_weight = teeth - lower
        # one gather + multiply + sum reads every tooth with linear interpolation between lags
        self._tooth_lags = np.concatenate([lower, lower + 1], axis=1)
        self._tooth_weights = np.concatenate(
            [(1.0 - upper_weight) * TOOTH_WEIGHTS, upper_weight * TOOTH_WEIGHTS], axis=1)
        whole = (TEETH % 1.0 == 0.0) / np.count_nonzero(TEETH % 1.0 == 0.0)  # mean over 1..4 periods
        self._beat_weights = np.concatenate([(1.0 - upper_weight) * whole, upper_weight * whole], axis=1)
        self._prior = np.exp(-0.5 * (np.log2(self.bpms / prior_bpm) / prior_octaves) ** 2)
        size = self.max_lag + 1
        self._history = np.zeros(2 * size)  # written twice so the last ``size`` values are one slice
        self._acf = np.zeros(size)
        self._product = np.zeros(size)
        self._lag_index = np.arange(size)
        self._settled = int(10 * memory_s * frame_rate) + size  # past this, every lag's weight is ~1
        self.reset()

    def push(self, value: float) -> None:
        """Add one envelope value: one multiply-add over all lags."""
        self._mean = self._mean_decay * self._mean + (1.0 - self._mean_decay) * value
        centred = value - self._mean
        size = self._acf.size
        self._head = (self._head + 1) % size
        self._pushed += 1
        self._history[self._head] = centred
        self._history[self._head + size] = centred
        past = self._history[self._head + 1:self._head + size + 1][::-1]  # past[lag]
        np.multiply(past, centred, out=self._product)
        self._acf *= self._decay
        self._acf += self._product

    def update(self) -> float:
        """Re-read the tempo from the autocorrelation; returns the period in hops."""
        # divide by the (forgetting-weighted) number of products each lag has summed so far, so that
        # long lags are not under-counted while the stream is young (that biases towards fast tempi)
        # (lags with under a second of products are left unnormalised: too few to trust)
        acf = self._acf
        if self._pushed < self._settled:
            young = np.maximum(self._pushed - self._lag_index, self.frame_rate)
            acf = acf / (1.0 - self._decay ** young)
        comb = np.einsum("ij,ij->i", np.maximum(acf, 0.0)[self._tooth_lags], self._tooth_weights)
        score = comb * self._prior
        best = int(np.argmax(score))
        if self._state is not None:
            lo = max(self._state - self._hold, 0)
            local = lo + int(np.argmax(score[lo:self._state + self._hold + 1]))
            # no hysteresis while the autocorrelation is still filling up: early choices are provisional
            margin = 1.0 + (self._switch_margin - 1.0) * min(1.0, self._pushed / self.max_lag)
            if score[best] < margin * score[local]:
                best = local
        self._state = best
        offset = 0.0
        if 0 < best < score.size - 1:
            left, mid, right = score[best - 1], score[best], score[best + 1]
            curvature = left - 2.0 * mid + right
            if curvature < 0.0:
                offset = 0.5 * (left - right) / curvature
        bpm = float(self.bpms[best]) * math.exp(offset * self._log_step)
        self.period = 60.0 * self.frame_rate / bpm
        # strength: how periodic the envelope is at the chosen beat, mean correlation at 1..4 periods
        periodicity = float(acf[self._tooth_lags[best]] @ self._beat_weights[best])
        self.strength = min(max(periodicity / acf[0], 0.0), 1.0) if acf[0] > 0.0 else 0.0
        return self.period

    def reset(self) -> None:
        self._history[:] = 0.0
        self._acf[:] = 0.0
        self._head = 0
        self._pushed = 0
        self._mean = 0.0
        self._state: int | None = None
        self.period = 60.0 * self.frame_rate / 120.0
        self.strength = 0.0


class BeatTracker:
    """Online beat tracker; feed any number of mono float32 samples at a time."""

    def __init__(self, sample_rate: int, hop: int | None = None, *, latency_hops: float = 1.0,
                 pll_gain: float = 0.9, lock_after_s: float = 1.0, silence_db: float = -65.0,
                 beats_in_phase_comb: int = 16, tempo_every: int = 4,
                 low_weight: float = 1.0, phase_decay: float = 0.93,
                 phase_margin: float = 1.3) -> None:
        if sample_rate <= 0:
            raise ValueError(f"sample rate must be positive, got {sample_rate}")
        self.sample_rate = int(sample_rate)
        self.hop = int(hop) if hop else default_hop(self.sample_rate)
        self.frame_rate = self.sample_rate / self.hop
        self._latency = latency_hops * self.hop  # envelope peak lags the onset by this many samples
        self._pll_gain = pll_gain
        self._lock_after = int(lock_after_s * self.frame_rate)
        self._silence_power = 10.0 ** (silence_db / 10.0)
        self._power_decay = float(np.exp(-1.0 / (0.1 * self.frame_rate)))
        self._silence_hold = int(0.5 * self.frame_rate)  # hops below the gate until confidence reaches 0
        self._comb_steps = np.arange(beats_in_phase_comb)
        self._comb_weights = phase_decay ** self._comb_steps
        self._tempo_every = tempo_every
        self._low_weight = low_weight
        self._phase_margin = phase_margin
        self.onsets = OnsetEnvelope(self.sample_rate, self.hop)
        self.tempo = TempoEstimator(self.frame_rate)
        # ring of the beat envelope; longer than the phase comb reaches back (beats x slowest period)
        reach = beats_in_phase_comb * 60.0 / MIN_BPM + 1.0
        self._raw = np.zeros(int(reach * self.frame_rate) + 4)
        self._envelope = np.zeros_like(self._raw)
        self._pending = np.zeros(self.hop, np.float32)
        self.reset()

    def reset(self) -> None:
        """Forget everything: the next ``process`` starts a new stream."""
        self.onsets.reset()
        self.tempo.reset()
        self._raw[:] = 0.0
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
        """Analyse ``samples`` (mono float32, any length); ``start`` is the sample clock of ``samples[0]``.

        Returns one ``BeatState`` per completed hop. A gap in the clock is filled with silence (a dropped
        block); a jump backwards, or a gap over 2 s, starts a new stream.
        """
        samples = np.asarray(samples, dtype=np.float32)
        if samples.ndim > 1:  # frames x channels: mix down rather than misread interleaved samples
            samples = samples.mean(axis=1, dtype=np.float32)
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
        now = self._clock
        power = float(np.dot(hop_samples, hop_samples)) / self.hop
        if not math.isfinite(power):  # NaN/inf from a broken source: treat as silence, keep going
            hop_samples[:] = 0.0
            power = 0.0
        self._power = self._power_decay * self._power + (1.0 - self._power_decay) * power
        if self._power > self._silence_power:
            self._silent_hops = 0
            self._active_hops += 1
        else:
            self._silent_hops += 1
        flux, low_flux = self.onsets.process(hop_samples)
        self._store_envelope(flux + self._low_weight * low_flux)
        self.tempo.push(flux)
        if self._frames % self._tempo_every == 0:
            self.tempo.update()
        period = self.tempo.period * self.hop  # samples
        activity = max(0.0, 1.0 - self._silent_hops / self._silence_hold)

        if not self._locked and activity > 0.0 and self._active_hops >= self._lock_after:
            period = self.tempo.update() * self.hop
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
                error = self._grid_beat_near(self._last_beat, period, hold=True) - self._last_beat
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
                self._locked = False  # a long silence: lock on afresh when sound returns
                self._active_hops = 0
            confidence = activity * self.tempo.strength
            span = max(self._next_beat - self._last_beat, 1.0)
            phase = min(max((now - self._last_beat) / span, 0.0), 1.0)
            next_beat = int(round(self._next_beat))
        else:
            confidence = phase = 0.0
            next_beat = now + int(period)
        bpm = 60.0 * self.sample_rate / period
        return BeatState(now, fired, beat_sample, bpm, confidence, next_beat, phase)

    def _store_envelope(self, value: float) -> None:
        """Keep the beat envelope, lightly smoothed (1-2-1) so a beat one hop early or late still counts."""
        size = self._envelope.size
        frame = self._frames
        self._raw[frame % size] = value
        if frame >= 1:
            self._envelope[(frame - 1) % size] = (0.5 * self._raw[(frame - 1) % size]
                                                  + 0.25 * (self._raw[(frame - 2) % size] + value))
        self._frames = frame + 1

    def _grid_beat_near(self, guess: float, period: float, hold: bool = False) -> float:
        """The beat position within half a period of ``guess`` that best fits the past envelope.

        Scores every candidate position by a decaying comb over the envelope at 0, 1, 2, ... periods
        earlier, so a single missing or extra onset cannot move the grid.
        """
        period_hops = period / self.hop
        origin = (self._clock - self._frames * self.hop) / self.hop  # frame 0 ended at origin + 1 hop
        # envelope frame f covers samples up to (f + 1) * hop; its peak marks an onset ``latency`` earlier
        guess_frame = (guess + self._latency) / self.hop - 1.0 - origin
        offsets = np.arange(-int(np.ceil(period_hops / 2.0)), int(np.ceil(period_hops / 2.0)) + 1)
        teeth = guess_frame + offsets[:, None] - period_hops * self._comb_steps[None, :]
        frames = np.rint(teeth).astype(np.intp)
        np.minimum(frames, self._frames - 2, out=frames)  # the newest frame is not smoothed yet
        score = self._envelope[frames % self._envelope.size] @ self._comb_weights
        best = int(np.argmax(score))
        if hold:
            # phase hysteresis: stay near the current grid (within 1/8 beat) unless a different phase,
            # e.g. the off-beat, fits clearly better; equal evidence must not flip the grid back and forth
            near = np.abs(offsets) <= period_hops / 8.0
            local = int(np.flatnonzero(near)[np.argmax(score[near])])
            if score[best] < self._phase_margin * score[local]:
                best = local
        return guess + offsets[best] * self.hop
