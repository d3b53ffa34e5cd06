"""The style recogniser: StyleFeatures -> StyleModel (linear class scores) -> StyleGlide, per video frame.

`StyleRecogniser.process(mel_frame, beat_state)` returns the blend weights the dance runtime takes
(float32, in the runtime's style order): an even blend until the classifier is confident, then
the chosen style, reached by a glide and left only for a clearly better one held for seconds.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from realtime.beats.tracker import BeatState
from realtime.mel import MelConfig
from realtime.style.features import StyleFeatures

FORMAT = "choreo-style-v1"
DEFAULT_STYLE_MODEL = Path(__file__).resolve().parents[2] / "models" / "style.npz"


class StyleModelError(RuntimeError):
    """The style model is missing, corrupt, or made for other features."""


class StyleModel:
    """Linear class scores on standardised features and their softmax, plain numpy: one 78 x 4
    product per decision (`models/train_style.py` fits them by a linear discriminant analysis).

    In stages by how much of the song is heard: stage k scores while under `until_s[k]` seconds
    are heard (the last stage's is inf). The features of a song's first seconds are a short
    summary and those later forget over 15 s, so an early model (fitted on songs' openings) and
    a late one (fitted on whole songs) each fit their part better than one model for both
    (docs/style.md)."""

    def __init__(self, styles: tuple[str, ...], until_s: np.ndarray, mean: np.ndarray, scale: np.ndarray,
                 weights: np.ndarray, bias: np.ndarray, meta: dict | None = None) -> None:
        """`until_s` [stages] (increasing, the last inf); `mean`, `scale` [stages, F];
        `weights` [stages, F, styles]; `bias` [stages, styles]."""
        self.styles = tuple(styles)
        self.until_s, self.mean, self.scale, self.weights, self.bias = until_s, mean, scale, weights, bias
        self.meta = meta or {}
        # standardisation folded into the product: one matmul per decision
        self._w = weights / scale[:, :, None]
        self._b = bias - np.einsum("sf,sfk->sk", mean / scale, weights)

    def predict(self, features: np.ndarray, heard_s: float | np.ndarray) -> np.ndarray:
        """Class probabilities [.., n_styles] in `styles` order of features [.., F] with `heard_s`
        seconds of the song heard (a number, or one per row)."""
        stage = np.searchsorted(self.until_s, heard_s, side="right")
        if np.ndim(stage) == 0:
            z = features @ self._w[stage] + self._b[stage]
        else:
            z = np.einsum("nf,nfk->nk", features, self._w[stage]) + self._b[stage]
        z = np.exp(z - z.max(axis=-1, keepdims=True))
        return z / z.sum(axis=-1, keepdims=True)

    def save(self, path: Path, meta: dict) -> None:
        """Write the weights (.npz) and their description (.json with the .npz's sha256)."""
        np.savez(path, until_s=self.until_s, mean=self.mean, scale=self.scale, weights=self.weights, bias=self.bias)
        digest = hashlib.sha256(path.read_bytes()).hexdigest()
        full = {"format": FORMAT, "styles": list(self.styles), **meta, "npz_sha256": digest}
        path.with_suffix(".json").write_text(json.dumps(full, indent=1) + "\n")

    @classmethod
    def load(cls, path: str | Path, mel_config: MelConfig, features: StyleFeatures) -> StyleModel:
        """Load and check: sha256, format, and that mel and feature parameters match."""
        path = Path(path)
        json_path = path.with_suffix(".json")
        for needed in (path, json_path):
            if not needed.is_file():
                raise StyleModelError(f"style model file not found: {needed}")
        try:
            meta = json.loads(json_path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as error:
            raise StyleModelError(f"corrupt style model metadata {json_path}: {error}") from None
        if not isinstance(meta, dict) or meta.get("format") != FORMAT:
            raise StyleModelError(f"{json_path} is not a {FORMAT} style model description")
        if hashlib.sha256(path.read_bytes()).hexdigest() != meta.get("npz_sha256"):
            raise StyleModelError(f"corrupt style model {path}: sha256 does not match {json_path.name}")
        for label, expected, got in (("mel", mel_config.describe(), meta.get("mel")),
                                     ("feature", features.describe(), meta.get("features"))):
            if got != json.loads(json.dumps(expected)):
                raise StyleModelError(f"style model {path.name} was trained with other {label} parameters "
                                      f"than this run uses ({json_path.name} '{label}' differs)")
        with np.load(path, allow_pickle=False) as arrays:
            parts = [np.asarray(arrays[k], np.float64) for k in ("until_s", "mean", "scale", "weights", "bias")]
        return cls(tuple(meta["styles"]), *parts, meta=meta)


class StyleGlide:
    """Probabilities in, smooth blend weights out: no flicker, no jumps.

    Probabilities, which come every `every` frames, are smoothed (`smooth_s`); the first style
    whose smoothed probability reaches `confident` is chosen (until then: the even blend), or the
    likeliest once probabilities have come for `decide_s` (a dancer must commit); another takes
    over only when it leads by `switch_margin` for `hold_s`. The weights move towards the choice
    along a straight line, at most 1 / (`glide_s` x fps) per frame for any weight, so a full switch
    takes `glide_s`. The defaults are the leave-one-song-out cross-validation's pick
    (docs/style.md).
    """

    def __init__(self, n_styles: int, fps: int, every: int = 1, confident: float = 0.55,
                 switch_margin: float = 0.2, hold_s: float = 1.5, glide_s: float = 2.0, smooth_s: float = 3.0,
                 decide_s: float = 6.0) -> None:
        self.n = n_styles
        self.confident, self.switch_margin = confident, switch_margin
        self._every = every
        self._hold = round(hold_s * fps)
        self._decide = round(decide_s * fps)
        self._step = 1.0 / (glide_s * fps)
        self._smooth = 1.0 - np.exp(-every / (smooth_s * fps))
        self.reset()

    def reset(self) -> None:
        self.choice: int | None = None
        self.smoothed = np.full(self.n, 1.0 / self.n)
        self.weights = np.full(self.n, 1.0 / self.n)
        self._target = self.weights.copy()
        self._moving = False
        self._leading = 0
        self._since: int | None = None  # frames since the first probabilities

    def process(self, probabilities: np.ndarray | None) -> np.ndarray:
        """One frame: new probabilities (or None: nothing new) -> weights [n] (sum 1); the same
        array until they move."""
        if self._since is not None:
            self._since += 1
        if probabilities is not None:
            if self._since is None:
                self._since = 0
            self.smoothed += self._smooth * (probabilities - self.smoothed)
            best = int(self.smoothed.argmax())
            if self.choice is None:
                if self.smoothed[best] >= self.confident or self._since >= self._decide:
                    self._choose(best)
            elif best != self.choice and self.smoothed[best] >= self.smoothed[self.choice] + self.switch_margin:
                self._leading += self._every  # frames the lead has held
                if self._leading >= self._hold:
                    self._choose(best)
            else:
                self._leading = 0
        if self._moving:
            gap = self._target - self.weights
            reach = float(np.abs(gap).max())
            self._moving = reach > self._step
            self.weights = self._target.copy() if not self._moving else self.weights + gap * (self._step / reach)
        return self.weights

    def _choose(self, index: int) -> None:
        self.choice = index
        self._leading = 0
        self._target = np.zeros(self.n)
        self._target[index] = 1.0
        self._moving = True


class StyleRecogniser:
    """The live stage: `process(mel_frame, beat_state)` -> float32 weights in `styles` order."""

    def __init__(self, mel_config: MelConfig, styles: list[str] | tuple[str, ...],
                 model_path: str | Path = DEFAULT_STYLE_MODEL) -> None:
        self.features = StyleFeatures(mel_config)
        self.model = StyleModel.load(model_path, mel_config, self.features)
        unknown = [s for s in styles if s not in self.model.styles]
        if unknown or len(styles) != len(self.model.styles):
            raise StyleModelError(f"the dance styles {', '.join(styles)} are not the style model's "
                                  f"({', '.join(self.model.styles)})")
        self.styles = tuple(styles)
        self._order = np.array([self.model.styles.index(s) for s in styles])
        self.glide = StyleGlide(len(styles), mel_config.fps, self.features.every)
        self.reset()

    def reset(self) -> None:
        """A new show: forget the music and go back to the even blend."""
        self.features.reset()
        self.glide.reset()
        self._seen: np.ndarray | None = None
        self._weights = np.full(len(self.styles), 1.0 / len(self.styles), np.float32)

    def new_song(self) -> None:
        """A new song starts with no pause (what 3 s of silence tells it otherwise): forget the
        music heard, keep the style chosen until the new song's evidence takes over (no jump)."""
        self.features.reset()

    def process(self, mel_frame: np.ndarray, beat_state: BeatState | None) -> np.ndarray:
        """One video frame. `beat_state`: the tracker's newest state (bpm, confidence) or None.
        The same read-only array comes back until the weights move."""
        vector = self.features.process(mel_frame, beat_state)
        weights = self.glide.process(None if vector is None
                                     else self.model.predict(vector, self.features.frames / self.features.fps))
        if weights is not self._seen:
            self._seen = weights
            self._weights = weights[self._order].astype(np.float32)
            self._weights.flags.writeable = False
        return self._weights

    @property
    def style(self) -> str:
        """The dominant style now (first in order on ties)."""
        return self.styles[int(self._weights.argmax())]
