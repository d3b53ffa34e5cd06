"""Causal ballroom-style recognition: the music picks the dance style (`--style auto`)."""

from realtime.style.features import StyleFeatures
from realtime.style.recogniser import (DEFAULT_STYLE_MODEL, StyleGlide, StyleModel, StyleModelError,
                                       StyleRecogniser)

AUTO = "auto"

__all__ = ["AUTO", "DEFAULT_STYLE_MODEL", "StyleFeatures", "StyleGlide", "StyleModel", "StyleModelError",
           "StyleRecogniser"]
