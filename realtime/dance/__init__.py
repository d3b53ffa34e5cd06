"""Streaming dance runtime (numpy + onnxruntime): the only thing the live show talks to."""

from realtime.dance.beat_input import BeatClock
from realtime.dance.runtime import (DEFAULT_MODEL, BeatPhase, DanceModelError, DanceRuntime,
                                    parse_style)

__all__ = ["BeatClock", "BeatPhase", "DEFAULT_MODEL", "DanceModelError", "DanceRuntime", "parse_style"]
