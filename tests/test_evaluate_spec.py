"""models.evaluate's model specs: each option reaches the runtime it builds."""

from __future__ import annotations

import json

import pytest

from models.evaluate import Candidate
from realtime.dance import DEFAULT_MODEL, DanceModelError


def test_the_accent_option_turns_the_models_accent_on_for_the_matched_dancer():
    model_accent = json.loads(DEFAULT_MODEL.with_suffix(".json").read_text())["beat_accent"]
    plain = Candidate.parse(str(DEFAULT_MODEL))
    accented = Candidate.parse(f"{DEFAULT_MODEL}@,accent")
    assert plain.runtime("bank", None).beat_accent is None  # matched: off by default
    assert accented.runtime("bank", None).beat_accent == model_accent
    assert "accent" in accented.label and "accent" not in plain.label
    assert Candidate.parse(f"{DEFAULT_MODEL}@,gen,noaccent").runtime("bank", None).beat_accent is None


def test_an_unknown_option_is_one_readable_error():
    with pytest.raises(DanceModelError, match="bad option 'acent'"):
        Candidate.parse(f"{DEFAULT_MODEL}@,acent")
