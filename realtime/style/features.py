"""StyleFeatures: a causal summary of the rhythm heard so far, one vector per decision.

From the engine's own log-mel frames (`realtime.mel.StreamingMel`) and the beat tracker's tempo:

* rhythm: a running autocorrelation of the mel onset flux (the mean rise of the log-mel bands
  from one frame to the next), read at fixed lags of 0.2 ... 4 s (where beat and bar come back:
  0.5 and 2 s for a cha-cha, 0.7 and 2.1 s for a waltz) and at 0.5 ... 8 beats of the tracker's
  period, so the bar length (3 beats for a waltz, 4 for the rest) shows whatever the tempo;
* rhythm, finely: the same autocorrelation at every frame lag up to 1.6 s (the shape of the beat:
  its half beats, swing, the "cha-cha-cha" between beats 4 and 1);
* timbre: the spectral shape, the mean log energy of 8 equal groups of mel bands less the frame's
  mean (loudness apart), a running mean (a tango's bandoneon and staccato strings against a
  cha-cha's Latin percussion at the same tempo);
* tempo: log2(BPM / 120) folded onto one octave (cos, sin: a tracker that hears 87 or 174 BPM
  says the same) and the tracker's confidence, each a running mean. The unfolded tempo was
  left out: the tracker's octave errors in a song's first seconds (a tango heard at half tempo)
  made it pull towards the wrong style;
* meter (`BeatMeter`, per tracker beat): 3/4 against 4/4 from the beat-synchronous spectrum
  (a beat sounds like the beats 3 and 6 before it in a waltz, 4 and 8 in the rest) and from where
  the bass onsets fall in a bar of 3 against a bar of 4 — the waltzes (80-88 BPM) sit among the
  rumbas' tempi, and the tracker's own meter is still at 4 on most waltz beats of the first 8 s;
  and the tracker's own evidence for it (`BeatState.meter_contrast`: how much more its heaviest
  bar slot of downbeat scores stands out under 3 than under 4), as it stands at the decision.

The spread of the spectral shape, the flux per band group, the flux per quarter of the beat, the
unfolded tempo, the beat tracker's meter (how often `BeatState.meter` says 3/4; in a song's first
15 s it says so for rumbas as often as for waltzes) and an autocorrelation of the bass onset at each
tracker beat at 1-6 beats were tried and left out: none raised the
leave-one-song-out cross-validation on the tracker shipped (docs/style.md). Running means weigh every frame equally for the first `memory_s` of music (so the
first seconds already give a usable vector), then forget with that time constant (a new song in a
live set takes over). Silent frames are skipped; `silence_reset_s` of silence starts the summary
afresh. The same object makes the training features (`models/train_style.py`) and the live ones.
"""

from __future__ import annotations

import math

import numpy as np

from realtime.beats.tracker import BeatState
from realtime.mel import MelConfig

BEAT_MULTIPLES = (0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0)
FIXED_LAGS_S = tuple(np.geomspace(0.2, 4.0, 16).round(3).tolist())
MAX_LAG_S = 8.0
SHORT_LAGS_S = 1.6  # every frame lag up to this
TIMBRE_GROUPS = 8
METER_LAGS = (3, 4, 6, 8)  # beats: a bar of 3 comes back at 3 and 6, a bar of 4 at 4 and 8
METER_GROUPS = 16  # band groups of the beat-synchronous spectrum
BASS_BANDS = 12  # the lowest mel bands: the bass onsets
METER_MEMORY_BEATS = 24.0
SLOT_DECAY = 0.9


class BeatMeter:
    """Two meter cues, updated once per tracker beat from the frames heard since the beat before.

    * `meter_spectral`: each beat's mean log-mel spectrum (16 band groups, less its mean) against
      the beats 3, 4, 6 and 8 before it: the running mean L1 distance d_L at each lag, and
      (d4 + d8 - d3 - d6) / (d3 + d4 + d6 + d8): above 0 when the music repeats every 3 beats (a
      waltz's oom-pah-pah), below when every 2 or 4;
    * `meter_bass`: the bass onset (rise of the 12 lowest mel bands) summed per beat into decaying
      slots, beat k into slot k mod 3 and k mod 4, and how far the heaviest slot stands out
      (max / mean - 1) under 3 less under 4: the bar's first beat carries the bass.

    Both are scale-free (loudness does not count) and 0 until the beats are there. A beat is
    noticed when the tracker's predicted next beat moves on by more than half a period.
    """

    def __init__(self, mel_config: MelConfig) -> None:
        self._sample_rate = mel_config.sample_rate
        n = mel_config.n_mels
        if n % METER_GROUPS:
            raise ValueError(f"the meter features need a multiple of {METER_GROUPS} mel bands, not {n}")
        self._groups = np.kron(np.eye(METER_GROUPS), np.full((n // METER_GROUPS, 1), 1.0 / (n // METER_GROUPS)))
        self._groups -= 1.0 / n
        self._lags = np.asarray(METER_LAGS)
        self._mel = np.zeros(n)
        self._history = np.zeros((max(METER_LAGS) + 1, METER_GROUPS))  # beat spectra, newest first
        self._slots = (np.zeros(3), np.zeros(4))
        self._distance = np.zeros(len(METER_LAGS))
        self.reset()

    def reset(self) -> None:
        """Forget the beats heard (a new song)."""
        self._mel[:] = 0.0
        self._frames = 0
        self._bass = 0.0
        self._next: float | None = None
        self._history[:] = 0.0
        for slots in self._slots:
            slots[:] = 0.0
        self._distance[:] = 0.0
        self.beats = 0
        self._compared = 0

    def process(self, mel_frame: np.ndarray, bass_rise: float, beat_state: BeatState | None) -> None:
        """One non-silent frame: its log-mel and bass onset, and the tracker's newest state."""
        self._mel += mel_frame
        self._frames += 1
        self._bass += bass_rise
        if beat_state is None or beat_state.bpm <= 0:
            return
        upcoming = beat_state.next_beat_sample
        half_period = 30.0 * self._sample_rate / beat_state.bpm  # samples
        if self._next is not None and upcoming - self._next > half_period:  # a phase correction moves it less
            self._beat()
        self._next = upcoming

    def _beat(self) -> None:
        spectrum = (self._mel / self._frames) @ self._groups
        bass = self._bass / self._frames
        self._mel[:] = 0.0
        self._frames = 0
        self._bass = 0.0
        self._history[1:] = self._history[:-1]
        self._history[0] = spectrum
        self.beats += 1
        if self.beats > max(METER_LAGS):
            self._compared += 1
            alpha = max(1.0 / self._compared, 1.0 / METER_MEMORY_BEATS)
            distance = np.abs(self._history[self._lags] - spectrum).sum(axis=1)  # the scale cancels below
            self._distance += alpha * (distance - self._distance)
        for slots in self._slots:
            slot = self.beats % slots.size
            slots[slot] = SLOT_DECAY * slots[slot] + bass

    def vector(self) -> tuple[float, float]:
        """(meter_spectral, meter_bass) now."""
        d3, d4, d6, d8 = self._distance.tolist()
        total = d3 + d4 + d6 + d8
        spectral = (d4 + d8 - d3 - d6) / total if total > 0 else 0.0
        stand_out = []
        for slots in self._slots:
            total = float(slots.sum())
            stand_out.append(float(slots.max()) * slots.size / total - 1.0 if total > 0 else 0.0)
        return spectral, stand_out[0] - stand_out[1]


class StyleFeatures:
    """Per-frame accumulators (a few small numpy operations); every `every_s` the feature vector."""

    def __init__(self, mel_config: MelConfig, memory_s: float = 15.0, silence_level: float = -10.0,
                 silence_reset_s: float = 3.0, every_s: float = 0.2, min_s: float = 3.0) -> None:
        self.fps = mel_config.fps
        self.every = max(1, round(every_s * self.fps))  # frames between feature vectors
        self._min_frames = round(min_s * self.fps)
        self._min_alpha = 1.0 / (memory_s * self.fps)
        self._silence_level = silence_level
        self._silence_frames = round(silence_reset_s * self.fps)
        self._lags = int(MAX_LAG_S * self.fps) + 1
        # Flux history, newest first, stored twice so that the last `lags` values are one slice
        self._ring = np.zeros(2 * self._lags)
        self._lag_axis = np.arange(self._lags, dtype=np.float64)
        self._fixed_lags = np.asarray(FIXED_LAGS_S) * self.fps
        self._beat_multiples = np.asarray(BEAT_MULTIPLES)
        self._short = round(SHORT_LAGS_S * self.fps)
        if mel_config.n_mels % TIMBRE_GROUPS:
            raise ValueError(f"the style features need a multiple of {TIMBRE_GROUPS} mel bands, "
                             f"not {mel_config.n_mels}")
        # band-group means less the frame's mean, as one product (of the running mean log-mel: the
        # timbre is linear in it); numpy's .mean() costs more than a sum on arrays this small
        # (10-20 us a call here), so the flux is a sum times 1/n too
        n = mel_config.n_mels
        self._timbre_matrix = np.kron(np.eye(TIMBRE_GROUPS), np.full((n // TIMBRE_GROUPS, 1), TIMBRE_GROUPS / n))
        self._timbre_matrix -= 1.0 / n
        self._per_band = 1.0 / n
        self.meter = BeatMeter(mel_config)
        # The running means that take each frame with the same weight, as one array updated in
        # place (means <- (1 - alpha) means + alpha sample: the fewest numpy calls a frame, the
        # same each frame): the flux autocorrelation at lags 0 ... max_lag, the log-mel per band.
        self._means = np.zeros(self._lags + n)
        self._acf, self._mel_mean = self._means[:self._lags], self._means[self._lags:]
        self._sample = np.zeros(self._lags + n)
        self._sample_acf, self._sample_mel = self._sample[:self._lags], self._sample[self._lags:]
        self.names = ([f"acf_{lag:g}_s" for lag in FIXED_LAGS_S]
                      + [f"acf_{m:g}_beats" for m in BEAT_MULTIPLES]
                      + ["tempo_octave_cos", "tempo_octave_sin", "tempo_confidence"]
                      + [f"acf_{k}_frames" for k in range(1, self._short + 1)]
                      + [f"timbre_{g}" for g in range(TIMBRE_GROUPS)]
                      + ["meter_spectral", "meter_bass", "meter_slots"])
        self.reset()

    @property
    def size(self) -> int:
        return len(self.names)

    def reset(self) -> None:
        """Forget the music: the next frame starts a new summary."""
        self.frames = 0  # non-silent frames summarised
        self._silent = 0
        self._previous: np.ndarray | None = None
        self._tempo = [0.0, 0.0, 0.0]  # running means: the tempo's octave cos and sin, confidence
        self._meter_contrast = 0.0  # the tracker's, at the newest state
        self._flux_mean = 0.0
        self._means[:] = 0.0
        self._ring[:] = 0.0
        self._at = 0
        self.meter.reset()

    def process(self, mel_frame: np.ndarray, beat_state: BeatState | None) -> np.ndarray | None:
        """Take one frame: log-mel [n_mels] and the tracker's newest state (None before its first).
        Every `every_s` once `min_s` of music is heard, return the features (for the classifier);
        else None (assembling them every frame would double the cost for a decision that moves in
        seconds)."""
        if float(mel_frame.max()) < self._silence_level:
            self._silent += 1
            if self._silent >= self._silence_frames and self.frames:
                self.reset()
            self._previous = None
            return None
        self._silent = 0
        previous = self._previous if self._previous is not None else mel_frame
        self._previous = mel_frame
        rise = np.maximum(mel_frame - previous, 0.0)
        flux = float(rise.sum()) * self._per_band
        self.meter.process(mel_frame, float(rise[:BASS_BANDS].sum()), beat_state)
        self.frames += 1
        alpha = max(1.0 / self.frames, self._min_alpha)
        bpm = float(beat_state.bpm) if beat_state is not None else 0.0
        self._meter_contrast = float(beat_state.meter_contrast) if beat_state is not None else 0.0
        if bpm > 0:
            turn = 2.0 * math.pi * math.log2(bpm / 120.0)
            sample = (math.cos(turn), math.sin(turn), float(beat_state.confidence))
        else:
            sample = (0.0, 0.0, 0.0)
        self._tempo = [mean + alpha * (value - mean) for mean, value in zip(self._tempo, sample)]
        # the autocorrelation's sample: the centred flux times its past, newest first
        self._flux_mean += alpha * (flux - self._flux_mean)
        centred = flux - self._flux_mean
        at, lags = self._at, self._lags
        self._ring[at] = self._ring[at + lags] = centred
        np.multiply(self._ring[at:at + lags], alpha * centred, out=self._sample_acf)
        np.multiply(mel_frame, alpha, out=self._sample_mel)
        self._means *= 1.0 - alpha
        self._means += self._sample
        self._at = (at - 1) % lags
        if self.frames % self.every or self.frames < self._min_frames:
            return None
        return self.vector(bpm)

    def vector(self, bpm: float) -> np.ndarray:
        """The features now, float64 [size] (zeros before any music); `bpm` places the beat lags."""
        out = np.zeros(self.size)
        fixed, beats, short = len(FIXED_LAGS_S), len(BEAT_MULTIPLES), self._short
        tempo = fixed + beats + len(self._tempo)
        acf, zero = self._acf, float(self._acf[0])
        if self.frames and zero > 0:
            lags = self._fixed_lags
            if bpm > 0:
                lags = np.concatenate((lags, self._beat_multiples * (60.0 * self.fps / bpm)))
            reach = min(self.frames, self._lags) - 1  # lags not yet heard read 0
            values = np.interp(lags, self._lag_axis, acf)
            values /= zero
            values[lags > reach] = 0.0
            out[:lags.size] = values
            out[tempo:tempo + short] = acf[1:short + 1]
            out[tempo:tempo + short] /= zero
            out[tempo + reach:tempo + short] = 0.0  # lag k sits at tempo + k - 1
        out[fixed + beats:tempo] = self._tempo
        timbre = tempo + short
        out[timbre:timbre + TIMBRE_GROUPS] = self._mel_mean @ self._timbre_matrix
        out[timbre + TIMBRE_GROUPS:-1] = self.meter.vector()
        out[-1] = self._meter_contrast
        return out

    def describe(self) -> dict:
        """The parameters a trained style model must match."""
        return {"beat_multiples": list(BEAT_MULTIPLES), "fixed_lags_s": list(FIXED_LAGS_S),
                "max_lag_s": MAX_LAG_S, "short_lags_s": SHORT_LAGS_S, "timbre_groups": TIMBRE_GROUPS,
                "meter_lags_beats": list(METER_LAGS), "meter_groups": METER_GROUPS, "bass_bands": BASS_BANDS,
                "meter_memory_beats": METER_MEMORY_BEATS, "slot_decay": SLOT_DECAY,
                "memory_s": 1.0 / (self._min_alpha * self.fps),
                "silence_level": self._silence_level, "silence_reset_s": self._silence_frames / self.fps,
                "every_frames": self.every, "min_frames": self._min_frames, "names": self.names}
