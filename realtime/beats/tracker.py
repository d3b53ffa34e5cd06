"""Causal online beat tracker: aubio onset envelope -> running-autocorrelation tempo -> phase-locked grid.

Stages (each with ``process``/``reset``, usable on a live stream or a file alike):

* ``OnsetEnvelope``  aubio's phase-vocoder magnitudes (numpy's FFT, every hop of a block at once) + mel
  filterbank, log-compressed spectral flux in four band groups per hop (and a log chroma, per hop, for the
  bars); the envelope weighs the kick's group four times.
* ``TempoEstimator`` exponentially forgetting autocorrelation of the envelope, read through a comb at
  half-period steps (0.5 ... 4 periods) of each candidate, so a candidate must also be divisible in two:
  this rejects the 3:2 and 4:3 errors that a plain multiples-only comb makes on music with a dense
  eighth-note grid. Weighted by a log-Gaussian tempo prior (the octave choice) whose centre and width
  follow the sound (where the onsets are, the spectral shape: ``tempo_model.json``), with sub-state
  interpolation (no BPM bias) and hysteresis against octave flips.
* ``OnsetActivation`` a small learned causal network (``onset_model.json``) over the last few hops' log-mel
  rise and spectral shape: how likely a beat is at each hop. The beat phase reads the envelope weighed
  by it (an onset that looks like a beat counts, an off-beat hi-hat less); the tempo reads the plain one.
* ``BarTracker``     the bar's first beat from a few features of each beat (its onsets, rhythm, spectral and
  chord change) and a small learned linear score (``bar_model.json``), in decaying per-meter slots; the
  meter (3 or 4) from how the beats repeat 3 and 4 beats apart.
* ``BeatTracker``    a beat grid that is predicted ahead of time and fires when the sample clock reaches the
  predicted beat; half a beat after each beat it re-estimates the phase from a comb over the last 16 beats
  of the activation-weighed envelope and pulls the next beat towards it (a PLL). A different phase
  (e.g. the off-beat) must fit 1.3x better to take over. So it keeps time through breaks and fills beats
  the envelope misses. Confidence falls to 0 within about a second of silence and no beats fire then.

Causal: a beat is reported in the hop that contains its predicted time (at most one hop late), with that
time on the sample clock. The hop is 11.6 ms at every sample rate.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import aubio
import numpy as np

REFERENCE_RATE = 44100
REFERENCE_HOP = 512  # 11.6 ms analysis hop at 44.1 kHz; scaled with the sample rate
BAND_GROUPS = ((0, 3), (3, 6), (6, 12), (12, 24))  # mel bands by register (< 130 Hz, < 300 Hz, < 1.3 kHz, above)
CHROMA_HZ = (80.0, 4000.0)  # FFT bins folded into the 12 pitch classes
RHYTHM_STEPS = 8  # the bar features read a beat's onsets in this many equal steps
MIN_BPM, MAX_BPM = 50.0, 270.0
BAR_MODEL = Path(__file__).with_name("bar_model.json")  # the downbeat model's weights
TEMPO_MODEL = Path(__file__).with_name("tempo_model.json")  # the tempo prior's weights
ONSET_MODEL = Path(__file__).with_name("onset_model.json")  # the learned beat activation's weights
SOUND_MEMORY_S = 5.0  # the running mean of the sound that the tempo prior reads
SOUND_LIMIT = 2.0  # standardised sound features are clipped to +-2: a sound unlike any trained on stays in range
SOUND_COLUMNS = len(BAND_GROUPS) + 24  # of OnsetEnvelope.features: the band-group flux and the log-mel bands
TEMPO_STEP = 0.01  # tempo candidates 1 % apart; the peak is interpolated between them
TEETH = np.arange(1, 9) / 2.0  # comb teeth per tempo candidate: ACF at 0.5, 1, ..., 4 periods
# The half-period teeth count 0.4: they reward a beat that divides in two (most music) without
# making a sparse pulse (clicks, a lone kick) lose to its own half tempo.
_TOOTH_SHARE = np.where(TEETH % 1.0 == 0.0, 1.0, 0.4)
TOOTH_WEIGHTS = _TOOTH_SHARE / _TOOTH_SHARE.sum()
# the onset envelope, of tempo and phase alike: the flux per band group weighed so, the kick's (< 130 Hz)
# four times; it marks the beat rather than the off-beat (before issue 16: everything below 300 Hz twice)
BEAT_BANDS = (4.0, 1.0, 1.0, 1.0)
COMB_FLOOR = 1e-3  # added to the comb (a correlation) before its log: no candidate scores -inf
# a level set by hand (``TempoEstimator.prefer``): a log-Gaussian this wide (octaves) around the tempo
# asked for, which then follows the tempo found (drift), so the comb picks the exact tempo near it
PREFER_SIGMA_OCTAVES = 0.1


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
    downbeat: bool = False  # the beat that fired in this hop is beat 1 of a bar
    bar_position: int = 1  # 1..meter: the beat in the bar of the latest beat
    meter: int = 4  # beats per bar (3 or 4)
    # how much more the heaviest bar slot stands out under 3 than under 4 (the meter's evidence; the
    # style recogniser reads it: waltz against rumba, docs/style.md)
    meter_contrast: float = 0.0


def default_hop(sample_rate: int) -> int:
    """The hop of 11.6 ms at this rate (256 at 22.05 kHz, 512 at 44.1, 557 at 48 kHz).

    The same hop duration at every rate keeps the analysis (and so the beats) the same at every rate.
    """
    return max(16, round(REFERENCE_HOP * sample_rate / REFERENCE_RATE))


def analysis_window(hop: int) -> int:
    """FFT window for a hop: the power of two nearest two hops (aubio's FFT takes only powers of two)."""
    return int(2 ** round(np.log2(2 * hop)))


class OnsetEnvelope:
    """Log-mel spectral flux of aubio's phase-vocoder frames, per band group; four floats per hop.

    The magnitude spectrum is that of ``aubio.pvoc`` (its "hanningz" window over the last ``window``
    samples; pvoc's half-window shift changes only the phase), computed with numpy for all the hops a
    block completes at once: one aubio call per hop cost 17 µs, most of it the phase nobody reads.
    The same matrix product also folds the spectrum into 12 pitch classes (a log chroma), and the
    flux is also summed per band group: what the bar features are made of (``features``).
    """

    BATCH = 64  # hops per FFT call; bounds memory when a whole file arrives in one block

    def __init__(self, sample_rate: int, hop: int, n_bands: int = 24, compression: float = 100.0) -> None:
        self.hop = hop
        self.window = analysis_window(hop)
        self._taper = np.asarray(aubio.window("hanningz", self.window), dtype=np.float64)
        bank = aubio.filterbank(n_bands, self.window)
        bank.set_mel_coeffs(float(sample_rate), 40.0, min(16000.0, sample_rate / 2.0 - 100.0))
        # aubio's mel triangles, then the chroma bins, with the compression folded in: one matrix product
        freqs = np.fft.rfftfreq(self.window, 1.0 / sample_rate)
        chroma_bins = np.flatnonzero((freqs > CHROMA_HZ[0]) & (freqs < CHROMA_HZ[1]))
        chroma = np.zeros((freqs.size, 12))
        chroma[chroma_bins, np.rint(12.0 * np.log2(freqs[chroma_bins] / 440.0)).astype(int) % 12] = 1.0
        mel = np.asarray(bank.get_coeffs(), dtype=np.float64).T
        self._spectra_t = np.ascontiguousarray(compression * np.concatenate([mel, chroma], axis=1))
        groups = len(BAND_GROUPS)
        self._sums = np.zeros((n_bands, groups))  # rise @ _sums = the flux per band group
        for column, (first, last) in enumerate(BAND_GROUPS):
            self._sums[first:last, column] = 1.0
        # the last window - hop samples (frames overlap), then room for a batch of hops
        self._kept = self.window - hop
        self._signal = np.zeros(self._kept + self.BATCH * hop, np.float32)
        step = self._signal.strides[0]  # frame i starts at sample i * hop: a strided view, no copy
        self._frames = np.lib.stride_tricks.as_strided(self._signal, (self.BATCH, self.window), (hop * step, step),
                                                       writeable=False)
        self._n_bands = n_bands
        # row 0: the previous hop's log spectra; then per hop (band-group flux, log-mel bands, log chroma)
        self._spectra = np.zeros((self.BATCH + 1, n_bands + 12))
        self._features = np.zeros((self.BATCH, groups + n_bands + 12))
        self.features = self._features[:0]

    def process(self, hops: np.ndarray) -> np.ndarray:
        """[n, 4]: the flux per band group (``BAND_GROUPS``) per hop of ``hops`` (float32 [n, hop],
        n <= BATCH).

        The groups are returned apart because the lowest (kick, bass) marks beats rather than off-beats.
        Afterwards ``features`` holds [n, 4 + 24 + 12] for the same hops: the flux per band group, the
        log-mel bands and the log chroma (valid until the next call).
        """
        n = hops.shape[0]
        end = self._kept + n * self.hop
        self._signal[self._kept:end] = hops.reshape(-1)
        magnitude = np.abs(np.fft.rfft(self._frames[:n] * self._taper, axis=1))
        self._signal[:self._kept] = self._signal[end - self._kept:end]
        spectra = self._spectra
        np.log1p(magnitude @ self._spectra_t, out=spectra[1:n + 1])
        bands = self._n_bands
        rise = np.maximum(spectra[1:n + 1, :bands] - spectra[:n, :bands], 0.0)
        flux = rise @ self._sums
        groups = len(BAND_GROUPS)
        features = self._features[:n]
        features[:, :groups] = flux
        features[:, groups:] = spectra[1:n + 1]
        self.features = features
        spectra[0] = spectra[n]
        return flux

    def reset(self) -> None:
        self._signal[:] = 0.0
        self._spectra[0] = 0.0


def sound_map() -> np.ndarray:
    """[SOUND_COLUMNS, 10]: the running mean of ``OnsetEnvelope.features``' first columns times this is
    what the tempo prior reads of the sound: the onset flux per band group (4; ``TempoEstimator`` makes
    it a share of the whole) and the mean-removed log-mel spectrum in 6 bands of 4 (level-free, so the
    prior does not move with the gain).
    """
    groups = len(BAND_GROUPS)
    mapping = np.zeros((SOUND_COLUMNS, groups + 6))
    mapping[np.arange(groups), np.arange(groups)] = 1.0
    mel = SOUND_COLUMNS - groups
    mapping[groups:, groups:] = -1.0 / mel
    for band in range(6):
        mapping[groups + 4 * band:groups + 4 * band + 4, groups + band] += 0.25
    return mapping


class BeatModelError(ValueError):
    """A beat model's weights file is missing or corrupt (one line, naming the file and its command)."""


def load_weights(path: Path, command: str, keys: tuple[str, ...]) -> dict:
    """A JSON weights file written by ``command`` holding ``keys``; a missing, unreadable or
    incomplete one is a BeatModelError."""
    try:
        weights = json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise BeatModelError(f"beat model {path} is missing or corrupt ({error}); rebuild it with "
                             f"`{command}`") from None
    if not isinstance(weights, dict) or not all(key in weights for key in keys):
        raise BeatModelError(f"beat model {path} is not a weights object with {', '.join(keys)}; "
                             f"rebuild it with `{command}`")
    return weights


def load_tempo_model(path: Path = TEMPO_MODEL) -> dict:
    """The tempo prior's weights (written by ``python -m realtime.beats.train_tempo``)."""
    return load_weights(path, "python -m realtime.beats.train_tempo", ("u", "u2", "mean", "scale"))


def load_onset_model(path: Path = ONSET_MODEL) -> dict:
    """The beat activation's weights (written by ``python -m realtime.beats.train_onsets``)."""
    return load_weights(path, "python -m realtime.beats.train_onsets",
                        ("context", "mean", "scale", "w1", "b1", "w2", "b2"))


class OnsetActivation:
    """A learned, causal beat activation: how likely a beat is at each hop, from the last few hops' sound.

    Hand-made flux marks every onset; a beat is an onset with a typical spectral shape (a kick, a
    bass note, a chord change) and a typical lead-up. A one-hidden-layer network over the last
    ``context`` hops of the log-mel rise and the mean-removed log-mel spectrum (24 bands each,
    standardised) gives the probability of an annotated beat within a hop (``onset_model.json``,
    fitted by ``python -m realtime.beats.train_onsets``). It reads only hops already heard. The tracker
    multiplies the onset envelope by it for the beat phase (so it cannot invent an onset, only weigh
    one); the tempo's autocorrelation reads the plain envelope (fed the activation too, it put more
    clips at a wrong level in cross-validation).
    """

    N_INPUTS = 48  # per hop: the log-mel rise and the mean-removed log-mel, 24 bands each

    def __init__(self, model: dict) -> None:
        self.context = int(model["context"])
        mean = np.asarray(model["mean"], dtype=np.float64)
        scale = np.asarray(model["scale"], dtype=np.float64)
        w1 = np.asarray(model["w1"], dtype=np.float64)
        b1 = np.asarray(model["b1"], dtype=np.float64)
        self._w2 = np.asarray(model["w2"], dtype=np.float64).reshape(-1)
        self._b2 = float(model["b2"])
        hidden = b1.size
        if (mean.size != self.N_INPUTS or scale.size != self.N_INPUTS
                or w1.shape != (self.context * self.N_INPUTS, hidden) or self._w2.size != hidden):
            raise ValueError(f"onset model needs {self.N_INPUTS} inputs per hop over its context, "
                             f"and matching layers")
        # the first layer reads the raw (rise, log-mel) rows: the mean removal over the bands and the
        # standardisation are linear, so they are folded into its weights (fewer steps per hop)
        bands = self.N_INPUTS // 2
        unmix = np.eye(self.N_INPUTS)
        unmix[bands:, bands:] -= 1.0 / bands
        per_hop = w1.reshape(self.context, self.N_INPUTS, hidden) / scale[None, :, None]
        self._w1 = np.ascontiguousarray((unmix @ per_hop).reshape(-1, hidden))
        self._b1 = b1 - np.einsum("i,kih->h", mean, per_hop)
        self._start = mean  # the raw row before the stream: standardised, zero (the training's padding)
        # the raw rows of the last context - 1 hops, then room for a batch; hop j's window is rows
        # j .. j + context - 1 read flat (a strided view made once, no copy)
        self._rows = np.zeros((self.context - 1 + OnsetEnvelope.BATCH, self.N_INPUTS))
        step = self._rows.strides[1]
        self._windows = np.lib.stride_tricks.as_strided(
            self._rows, (OnsetEnvelope.BATCH, self.context * self.N_INPUTS), (self.N_INPUTS * step, step),
            writeable=False)
        self._mel = np.zeros((OnsetEnvelope.BATCH + 1, bands))  # the log-mel of the hop before, then a batch's
        self.reset()

    def process(self, features: np.ndarray) -> np.ndarray:
        """[n]: the beat activation (0..1) of each hop of ``OnsetEnvelope.features`` [n, 40]."""
        n = features.shape[0]
        groups, bands = len(BAND_GROUPS), self.N_INPUTS // 2
        kept = self.context - 1
        rows = self._rows[kept:kept + n]
        mel = self._mel
        mel[1:n + 1] = features[:, groups:groups + bands]
        np.subtract(mel[1:n + 1], mel[:n], out=rows[:, :bands])
        np.maximum(rows[:, :bands], 0.0, out=rows[:, :bands])
        rows[:, bands:] = mel[1:n + 1]
        mel[0] = mel[n]
        hidden = self._windows[:n] @ self._w1
        hidden += self._b1
        np.maximum(hidden, 0.0, out=hidden)
        activation = 1.0 / (1.0 + np.exp(-(hidden @ self._w2 + self._b2)))
        self._rows[:kept] = self._rows[n:n + kept]
        return activation

    def reset(self) -> None:
        self._rows[:] = self._start
        self._mel[0] = 0.0


class TempoEstimator:
    """Beat period (in hops) from an exponentially forgetting autocorrelation of the onset envelope.

    The metrical level is a prior over log tempo, ``(a + w.z) u + (b + v.z) u^2`` with u = log2(bpm / 100)
    and z the standardised features of the last few seconds' sound (``sound_map``), added to the log comb: a
    log-Gaussian whose centre and width follow the sound (blues or reggae at 170 BPM and country at 60
    sound different). Fitted by ``python -m realtime.beats.train_tempo`` (a softmax over the tempo
    candidates, the annotated tempo the target); ``model=None`` loads ``tempo_model.json``.
    """

    PENDING = 64  # envelope values buffered before the autocorrelation takes them in one product
    N_SOUND = 10  # features of the sound (sound_map's columns)

    def __init__(self, frame_rate: float, memory_s: float = 4.0, switch_margin: float = 1.4,
                 model: dict | None = None) -> None:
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
        model = load_tempo_model() if model is None else model
        self._linear = np.asarray(model["u"], dtype=np.float64)  # [a, w...]
        self._square = np.asarray(model["u2"], dtype=np.float64)  # [b, v...]
        if self._linear.size != self.N_SOUND + 1 or self._square.size != self.N_SOUND + 1:
            raise ValueError(f"tempo model needs {self.N_SOUND + 1} weights per term")
        self._sound_mean = np.asarray(model["mean"], dtype=np.float64)
        self._sound_scale = np.asarray(model["scale"], dtype=np.float64)
        self._log_tempo = np.log2(self.bpms / 100.0)
        self._sound_decay = float(np.exp(-1.0 / (SOUND_MEMORY_S * frame_rate)))
        self._sound_powers = self._sound_decay ** np.arange(OnsetEnvelope.BATCH + 1)
        steps = np.arange(OnsetEnvelope.BATCH)
        lags = steps[:, None] - steps[None, :]
        self._sound_steps = np.tril((1.0 - self._sound_decay) * self._sound_decay ** np.maximum(lags, 0))
        self._sound_map = sound_map()
        self._prior_weights = np.stack([self._linear, self._square])  # prior = (weights @ [1, z]) @ basis
        self._prior_basis = np.stack([self._log_tempo, self._log_tempo ** 2])
        self._plain_prior = self._prior_weights[:, 0] @ self._prior_basis
        size = self.max_lag + 1
        # the centred envelope, oldest first: the last size - 1 values taken in, then those pending;
        # row j of ``_windows`` is pending value j with the size - 1 values before it
        self._values = np.zeros(size - 1 + self.PENDING)
        self._windows = np.lib.stride_tricks.sliding_window_view(self._values, size)
        self._decay_powers = self._decay ** np.arange(self.PENDING + 1)
        self._acf = np.zeros(size)
        self._settled = int(10 * memory_s * frame_rate) + size  # past this, every lag's weight is ~1
        # 1 - decay ** (products summed at a lag), floored at one second, by pushes - lag + size: the
        # normaliser of a young autocorrelation is one reversed slice of this
        young = np.maximum(np.arange(-size, self._settled + 1), frame_rate)
        self._young_weights = 1.0 - self._decay ** young
        self.reset()

    def hear(self, features: np.ndarray) -> None:
        """Take a batch of ``OnsetEnvelope.features`` [n, 40], the hops about to be pushed, into the running
        mean of the sound; each ``update`` reads the mean as of its newest pushed hop (so the block size
        does not matter)."""
        n = features.shape[0]
        if not n:
            return
        rows = features[:, :SOUND_COLUMNS]
        last = rows[0] if self._sound_rows is None else self._sound_rows[-1]
        # mean after hop j of the batch: decay^(j+1) last + (1 - decay) sum_i<=j decay^(j-i) row_i
        self._sound_rows = self._sound_powers[1:n + 1, None] * last + self._sound_steps[:n, :n] @ rows
        self._sound_from = self._pushed

    def _prior(self) -> np.ndarray:
        """The log tempo prior for the sound as of the newest pushed hop."""
        if self._sound_rows is None:
            return self._plain_prior
        newest = min(max(self._pushed - self._sound_from - 1, 0), len(self._sound_rows) - 1)
        sound = self._sound_rows[newest] @ self._sound_map
        sound[:len(BAND_GROUPS)] /= max(float(sound[:len(BAND_GROUPS)].sum()), 1e-9)  # the onset shares
        self.sound = sound
        z = (sound - self._sound_mean) / self._sound_scale
        np.minimum(np.maximum(z, -SOUND_LIMIT, out=z), SOUND_LIMIT, out=z)
        return (self._prior_weights[:, 1:] @ z + self._prior_weights[:, 0]) @ self._prior_basis

    def push(self, value: float) -> None:
        """Add one envelope value (taken into the autocorrelation at the next ``update``)."""
        self._mean = self._mean_decay * self._mean + (1.0 - self._mean_decay) * value
        self._values[self._end] = value - self._mean
        self._end += 1
        self._pushed += 1
        if self._end == self._values.size:
            self._take_pending()

    def _take_pending(self) -> None:
        """acf = decay^k acf + sum_j decay^(k-1-j) x_j past_j over the k pending values: one product."""
        kept = self._values.size - self.PENDING
        count = self._end - kept
        if not count:
            return
        values = self._values[kept:self._end]
        weights = values * self._decay_powers[count - 1::-1][:count]
        products = weights @ self._windows[:count]  # products[size - 1 - lag]
        self._acf *= self._decay_powers[count]
        self._acf += products[::-1]
        self._values[:kept] = self._values[count:count + kept]
        self._end = kept

    def update(self) -> float:
        """Re-read the tempo from the autocorrelation; returns the period in hops."""
        self._take_pending()
        # divide by the (forgetting-weighted) number of products each lag has summed so far, so that
        # long lags are not under-counted while the stream is young (that biases towards fast tempi)
        # (lags with under a second of products are left unnormalised: too few to trust)
        acf = self._acf
        if self._pushed < self._settled:
            acf = acf / self._young_weights[self._pushed + 1:self._pushed + acf.size + 1][::-1]
        comb = np.einsum("ij,ij->i", np.maximum(acf, 0.0)[self._tooth_lags], self._tooth_weights)
        zero_lag = acf[0].item()
        # the log of the comb over the envelope's power (a correlation), so the prior's weight does not
        # depend on the loudness
        self.log_comb = np.log(comb / zero_lag + COMB_FLOOR) if zero_lag > 0.0 else np.zeros(comb.size)
        score = self.log_comb + self._prior()
        if self.preferred is not None:
            score = score - 0.5 * (np.log2(self.bpms / self.preferred) / PREFER_SIGMA_OCTAVES) ** 2
        best = int(score.argmax())
        if self._state is not None:
            lo = max(self._state - self._hold, 0)
            local = lo + int(score[lo:self._state + self._hold + 1].argmax())
            # no hysteresis while the autocorrelation is still filling up: early choices are provisional
            margin = 1.0 + (self._switch_margin - 1.0) * min(1.0, self._pushed / self.max_lag)
            if score[best] < math.log(margin) + score[local]:
                best = local
        self._state = best
        offset = 0.0
        if 0 < best < score.size - 1:
            left, mid, right = score[best - 1:best + 2].tolist()
            curvature = left - 2.0 * mid + right
            if curvature < 0.0:
                offset = 0.5 * (left - right) / curvature
        bpm = self.bpms[best].item() * math.exp(offset * self._log_step)
        self.period = 60.0 * self.frame_rate / bpm
        if self.preferred is not None:
            self.preferred = bpm
        # strength: how periodic the envelope is at the chosen beat, mean correlation at 1..4 periods
        periodicity = float(acf[self._tooth_lags[best]] @ self._beat_weights[best])
        self.strength = min(max(periodicity / zero_lag, 0.0), 1.0) if zero_lag > 0.0 else 0.0
        return self.period

    def prefer(self, bpm: float | None) -> None:
        """Hold the metrical level near `bpm` (a level set by hand: twice or half the tempo heard),
        following the music's drift from there; None hands the level back to the comb and prior."""
        self.preferred = None if bpm is None else float(bpm)
        if bpm is not None:
            self._state = int(np.abs(np.log(self.bpms / bpm)).argmin())  # (no hysteresis back to the old level)

    def reset(self) -> None:
        self.preferred: float | None = None  # the level set by hand (BPM), or None
        self._values[:] = 0.0
        self._end = self._values.size - self.PENDING
        self._acf[:] = 0.0
        self._pushed = 0
        self._mean = 0.0
        self._state: int | None = None
        self._sound_rows: np.ndarray | None = None  # running mean of the SOUND_COLUMNS after each hop heard
        self._sound_from = 0  # hops pushed before the first of those
        self.sound: np.ndarray | None = None  # the sound features the last update's prior read (unscaled)
        self.log_comb = np.zeros(self.bpms.size)  # the last log comb score per candidate (train_tempo reads it)
        self.period = 60.0 * self.frame_rate / 120.0
        self.strength = 0.0


class BarTracker:
    """Meter (3 or 4) and the bar's first beat, causally, from a few features of each grid beat.

    A bar tends to start where the bass hits, the snare does not, and the harmony changes. Each beat
    gets 43 features: the onset strength at the beat in four band groups, how far the beat's mean
    spectrum moved from the beat before (four groups), how far its chroma moved from one and from two
    beats before, the signed change of bass energy, and the beat's rhythm: the log onset strength per
    band group in 8 equal steps of the beat (the kick on 1, the snare on 2 and 4, the eighths between) —
    each divided by its running mean. A linear score over a beat's features and those of its
    neighbours (so "the beat before the snare" can count), learned by ``python -m
    realtime.beats.train_bars`` to pick the downbeat among the beats of a bar (``bar_model.json``), is
    summed for each meter in decaying slots of beats k mod meter: the bar starts at the heaviest slot.
    The meter is where the bar repeats: a beat's spectrum and features are compared with those 2 to 9
    beats before (running means of the distance), and 3 wins when the distance dips deeper at 3 and 6
    beats than at 4 and 8 (with a small share of the slots' contrast, and a margin against flips).
    """

    METERS = (3, 4)
    N_FEATURES = 43
    N_ACCENTS = 11  # of them, the onset, spectral, chroma and bass ones (then the rhythm steps)
    N_BANDS = 24  # the mean log-mel spectrum of a beat (OnsetEnvelope's bands), which the meter compares
    CONTEXT = 3  # the beat before, the beat, the beat after
    PAIRS = ((3, 4), (6, 8))  # the repeat distances (beats) of 3/4 against 4/4

    def __init__(self, model: dict | None = None, decay: float = 0.9, mean_decay: float = 0.95,
                 meter_margin: float = 0.1, repeat_decay: float = 0.95, features_share: float = 0.3,
                 contrast_share: float = 0.03) -> None:
        model = load_bar_model() if model is None else model
        self._weights = np.asarray(model["weights"], dtype=np.float64)
        self._bias = float(model["bias"])
        if self._weights.size != self.N_FEATURES * self.CONTEXT:
            raise ValueError(f"bar model needs {self.N_FEATURES * self.CONTEXT} weights, has {self._weights.size}")
        self._decay = decay
        self._mean_decay = mean_decay
        self._meter_margin = meter_margin
        self._repeat_decay = repeat_decay
        self._features_share = features_share  # the normalised features' weight beside the spectrum's
        self._contrast_share = contrast_share
        self._lags = np.arange(min(min(p) for p in self.PAIRS) - 1, max(max(p) for p in self.PAIRS) + 2)
        self._dip_at = np.asarray([lag for pair in self.PAIRS for lag in pair]) - self._lags[0]  # where dips are read
        self._dip_sign = np.asarray([1.0, -1.0] * len(self.PAIRS))  # 3/4's lags for, 4/4's against
        self._means = np.zeros(self.N_FEATURES)
        self._recent = np.zeros((self.CONTEXT, self.N_FEATURES))  # normalised features, oldest first
        self._sounds = np.zeros((int(self._lags[-1]), self.N_BANDS + self.N_ACCENTS))
        self.reset()

    def reset(self) -> None:
        self._slots = {m: [0.0] * m for m in self.METERS}
        self._first = {m: 0 for m in self.METERS}
        self.contrast = 0.0  # the heaviest slot's lead over the slots' mean, under 3 less under 4
        self._means[:] = 0.0
        self._recent[:] = 0.0
        self._recent_at = [0] * self.CONTEXT  # the samples of those beats
        self._sounds[:] = 0.0  # what the meter compares, of the last beats (a ring, newest at _heard - 1)
        self._heard = 0  # beats put in it
        self._distance = np.zeros(self._lags.size)  # decaying sums of the distance at each lag
        self._count = np.zeros(self._lags.size)  # and of their terms
        self._beats = 0  # grid beats so far
        self.meter = 4
        self.position = 1
        self.context: np.ndarray | None = None  # the last scored beat's inputs, and its sample
        self.scored_at = 0

    def process(self, features: np.ndarray, spectrum: np.ndarray, at: int) -> tuple[int, int]:
        """Take the raw features and mean log-mel spectrum of the beat before last (at sample ``at``);
        returns (bar position, meter) of the new beat.

        The features of beat k arrive at beat k + 1; beat k is scored at beat k + 2, once its
        neighbour's are in.
        """
        self._beats += 1
        described = self._beats - 2  # the beat these features describe (-1 on the first beat)
        if described >= 0:
            fresh = self._means <= 0.0
            self._means = np.where(fresh, np.abs(features),
                                   self._mean_decay * self._means + (1.0 - self._mean_decay) * np.abs(features))
            self._recent[:-1] = self._recent[1:]
            self._recent[-1] = features / np.maximum(self._means, 1e-9)
            self._recent_at = self._recent_at[1:] + [at]
            self._hear_repeat(np.concatenate([spectrum - spectrum.mean(),
                                              self._features_share * self._recent[-1, :self.N_ACCENTS]]))
        scored = described - 1
        if scored >= 1:
            self.context = self._recent.reshape(-1).copy()
            self.scored_at = self._recent_at[1]
            self._score(scored, float(self.context @ self._weights) + self._bias)
        evidence = self._repeat_evidence() + self._contrast_share * self.contrast
        if evidence > self._meter_margin:
            self.meter = 3
        elif evidence < -self._meter_margin:
            self.meter = 4
        new = self._beats - 1
        self.position = (new - self._first[self.meter]) % self.meter + 1
        return self.position, self.meter

    def _hear_repeat(self, sound: np.ndarray) -> None:
        """Add one beat's distances (mean absolute difference) to the beats 2..9 before it."""
        ring = self._sounds
        seen = self._lags <= self._heard
        before = ring[(self._heard - self._lags[seen]) % ring.shape[0]]
        self._distance[seen] = self._repeat_decay * self._distance[seen] + np.abs(before - sound).mean(axis=1)
        self._count[seen] = self._repeat_decay * self._count[seen] + 1.0
        ring[self._heard % ring.shape[0]] = sound
        self._heard += 1

    def _repeat_evidence(self) -> float:
        """How much deeper the distance dips at 3 and 6 beats than at 4 and 8 (a dip: the log of the mean
        of the neighbouring lags' distances over the lag's); a pair counts once all its lags have a term
        (3 against 4 from the sixth beat, 6 against 8 from the tenth)."""
        log_distance = np.log(self._distance / np.maximum(self._count, 1e-9) + 1e-9)
        at = self._dip_at
        dips = np.logaddexp(log_distance[at - 1], log_distance[at + 1]) - math.log(2.0) - log_distance[at]
        heard = (self._count[at + 1] > 0.0).reshape(-1, 2).all(axis=1).repeat(2)
        return float(dips[heard] @ self._dip_sign[heard])

    def _score(self, beat: int, logit: float) -> None:
        """Add one beat's downbeat score to its slot under each meter; re-pick the bar start."""
        contrast = {}
        for meter, slots in self._slots.items():
            slot = beat % meter
            slots[slot] = self._decay * slots[slot] + logit
            heaviest = max(range(meter), key=slots.__getitem__)
            if slots[heaviest] > slots[self._first[meter]]:
                self._first[meter] = heaviest
            contrast[meter] = slots[self._first[meter]] - sum(slots) / meter
        self.contrast = contrast[3] - contrast[4]


def load_bar_model(path: Path = BAR_MODEL) -> dict:
    """The downbeat model's weights (written by ``python -m realtime.beats.train_bars``)."""
    return load_weights(path, "python -m realtime.beats.train_bars", ("weights", "bias"))


class BeatTracker:
    """Online beat tracker; feed any number of mono float32 samples at a time."""

    def __init__(self, sample_rate: int, hop: int | None = None, *, latency_hops: float = 1.0,
                 pll_gain: float = 0.9, lock_after_s: float = 1.0, silence_db: float = -65.0,
                 beats_in_phase_comb: int = 16, tempo_every: int = 4,
                 band_weights: tuple[float, ...] = BEAT_BANDS,
                 phase_decay: float = 0.93,
                 phase_margin: float = 1.3, bar_model: dict | None = None,
                 tempo_model: dict | None = None, onset_model: dict | None = None) -> None:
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
        self._band_weights = np.asarray(band_weights, dtype=np.float64)  # the onset envelope per band group
        self._phase_margin = phase_margin
        self.onsets = OnsetEnvelope(self.sample_rate, self.hop)
        self.tempo = TempoEstimator(self.frame_rate, model=tempo_model)
        self.bars = BarTracker(bar_model)
        self.activation = OnsetActivation(load_onset_model() if onset_model is None else onset_model)
        # ring of the beat envelope; longer than the phase comb reaches back (beats x slowest period)
        reach = beats_in_phase_comb * 60.0 / MIN_BPM + 1.0
        self._envelope = np.zeros(int(reach * self.frame_rate) + 4)
        # per frame, in rings like the envelope's (written a batch at a time): band-group flux, log-mel
        # bands and log chroma, which the bar features read once per beat
        self._frame_features = np.zeros((self._envelope.size, self.onsets.features.shape[1]))
        bands = self._frame_features.shape[1] - len(BAND_GROUPS) - 12
        self._last_spectrum = np.zeros(bands)  # the mean log-mel of the beat before
        self._last_chroma = np.zeros((2, 12))  # the centred, unit chroma of the two beats before
        self._pending = np.zeros(self.hop, np.float32)
        self.reset()

    def reset(self) -> None:
        """Forget everything: the next ``process`` starts a new stream."""
        self.onsets.reset()
        self.tempo.reset()
        self.bars.reset()
        self.activation.reset()
        self._envelope[:] = 0.0
        self._frame_features[:] = 0.0
        self._beat_frame = 0  # the first frame of the beat now playing
        self._last_spectrum[:] = 0.0
        self._last_chroma[:] = 0.0
        self._raw_before = self._raw_last = 0.0  # the two newest raw envelope values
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
        hop = self.hop
        if self._filled + samples.size < hop:
            self._pending[self._filled:self._filled + samples.size] = samples
            self._filled += samples.size
            return []
        if self._filled:
            samples = np.concatenate([self._pending[:self._filled], samples])
        count = samples.size // hop
        rest = samples[count * hop:]
        states: list[BeatState] = []
        batch = self.onsets.BATCH
        for first in range(0, count, batch):
            hops = samples[first * hop:min(count, first + batch) * hop].reshape(-1, hop)
            powers = np.einsum("ij,ij->i", hops, hops).tolist()
            if not all(map(math.isfinite, powers)):  # NaN/inf from a broken source: treat as silence
                broken = [i for i, power in enumerate(powers) if not math.isfinite(power)]
                hops = hops.copy()
                hops[broken] = 0.0
                for i in broken:
                    powers[i] = 0.0
            flux = self.onsets.process(hops) @ self._band_weights
            beats = flux * self.activation.process(self.onsets.features)
            self._keep_features(self.onsets.features)
            self.tempo.hear(self.onsets.features)
            for power, value, beat in zip(powers, flux.tolist(), beats.tolist()):
                states.append(self._step(power / hop, value, beat))
        self._pending[:rest.size] = rest
        self._filled = rest.size
        return states

    def set_level(self, factor: float | None) -> bool:
        """Dance at `factor` (2 or 0.5: the operator's x2 / half button) times the tempo heard now,
        held there as the music drifts, until None hands the level back. False (nothing changes)
        while no tempo is locked or when the new tempo lies outside MIN_BPM..MAX_BPM."""
        if factor is None:
            self.tempo.prefer(None)
            return True
        target = 60.0 * self.frame_rate / self.tempo.period * factor
        if not self._locked or not MIN_BPM <= target <= MAX_BPM:
            return False
        self.tempo.prefer(target)
        self.tempo.period = 60.0 * self.frame_rate / target  # the grid moves to it at the next beat
        self.bars.reset()  # the bar counts afresh at the new level
        return True

    def _step(self, power: float, value: float, beat: float) -> BeatState:
        """One hop of the beat grid from its mean power, onset envelope value (the tempo's) and that
        value weighed by the beat activation (the phase's) (Python scalars: numpy's per-call cost on
        scalars would be most of a hop's)."""
        self._clock += self.hop
        now = self._clock
        self._power = self._power_decay * self._power + (1.0 - self._power_decay) * power
        if self._power > self._silence_power:
            self._silent_hops = 0
            self._active_hops += 1
        else:
            self._silent_hops += 1
        self._store_envelope(beat)
        self.tempo.push(value)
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
            self.bars.reset()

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
                    beat_sample = round(self._next_beat)
                self._bar_step()
                self._last_beat = self._next_beat
                self._next_beat = self._last_beat + period
                self._corrected = False
            if activity == 0.0 and self._silent_hops > 4 * self._silence_hold:
                self._locked = False  # a long silence: lock on afresh when sound returns
                self._active_hops = 0
                self.tempo.prefer(None)  # (and a level set by hand was for the music before it)
            confidence = activity * self.tempo.strength
            span = max(self._next_beat - self._last_beat, 1.0)
            phase = min(max((now - self._last_beat) / span, 0.0), 1.0)
            next_beat = round(self._next_beat)
        else:
            confidence = phase = 0.0
            next_beat = now + int(period)
        bpm = 60.0 * self.sample_rate / period
        position = self.bars.position
        return BeatState(now, fired, beat_sample, bpm, confidence, next_beat, phase,
                         fired and position == 1, position, self.bars.meter, self.bars.contrast)

    def _keep_features(self, features: np.ndarray) -> None:
        """Store a batch's per-hop bar features in the ring, at the frames its hops will have."""
        ring = self._frame_features
        first = self._frames % ring.shape[0]
        if first + features.shape[0] <= ring.shape[0]:
            ring[first:first + features.shape[0]] = features
        else:
            ring[(first + np.arange(features.shape[0])) % ring.shape[0]] = features

    def _bar_step(self) -> None:
        """At a grid beat: hand the bar tracker the features of the beat that just ended."""
        ring = self._frame_features
        groups = len(BAND_GROUPS)
        played = ring[np.arange(self._beat_frame, max(self._frames, self._beat_frame + 1)) % ring.shape[0]]
        self._beat_frame = self._frames
        mean = played[:, groups:-12].mean(axis=0)
        moved = np.abs(mean - self._last_spectrum)
        change = [float(moved[first:last].sum()) for first, last in BAND_GROUPS]
        low = BAND_GROUPS[0][1]
        bass = float(mean[:low].mean() - self._last_spectrum[:low].mean())
        chroma = played[:, -12:].mean(axis=0)
        chroma -= chroma.mean()
        chroma /= max(float(np.linalg.norm(chroma)), 1e-9)
        harmony = (1.0 - self._last_chroma @ chroma).tolist()  # against one and two beats before
        self._last_spectrum[:] = mean
        self._last_chroma[1] = self._last_chroma[0]
        self._last_chroma[0] = chroma
        origin = (self._clock - self._frames * self.hop) / self.hop
        frame = round((self._last_beat + self._latency) / self.hop - 1.0 - origin)
        near = np.arange(max(frame - 2, 0), max(min(frame + 3, self._frames), 1)) % ring.shape[0]
        accent = ring[near, :groups].max(axis=0).tolist()
        # the beat's rhythm: the strongest onset per band group in each of RHYTHM_STEPS equal steps from
        # just before the beat to just before the next
        steps = frame - 2.0 + np.arange(RHYTHM_STEPS + 1) * ((self._next_beat - self._last_beat) / self.hop
                                                               / RHYTHM_STEPS)
        starts = np.minimum(np.maximum(np.rint(steps[:-1]).astype(int), 0), self._frames - 1)
        stops = np.maximum(np.minimum(np.rint(steps[1:]).astype(int), self._frames), starts + 1)
        # one gather: each step's frames, padded with its last frame (which leaves the maximum as it is)
        frames = np.minimum(starts[:, None] + np.arange(int((stops - starts).max()))[None, :], stops[:, None] - 1)
        rhythm = ring[frames % ring.shape[0], :groups].max(axis=1).reshape(-1)
        self.bars.process(np.concatenate([accent, change, harmony, [bass], np.log1p(rhythm)]), mean,
                          round(self._last_beat))

    def _store_envelope(self, value: float) -> None:
        """Keep the beat envelope, lightly smoothed (1-2-1) so a beat one hop early or late still counts."""
        frame = self._frames
        if frame >= 1:
            self._envelope[(frame - 1) % self._envelope.size] = (0.5 * self._raw_last
                                                                 + 0.25 * (self._raw_before + value))
        self._raw_before, self._raw_last = self._raw_last, value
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
        return guess + int(offsets[best]) * self.hop
