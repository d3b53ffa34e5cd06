"""The dance benchmark runs on the shipped model and reports both costs (figures are not asserted:
speed is measured by the benchmark, not by tests)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from realtime.dance.bench import run

MODELS = Path(__file__).resolve().parents[1] / "models"


@pytest.mark.parametrize("name,recomputes", [
    ("cdhc.onnx", ("recompute_receptive_field", "recompute_1024_frames")),
    ("lstm_mdn.onnx", ("recompute_1024_frames",)),  # recurrent: no finite receptive field
])
def test_bench_reports_step_and_recompute_costs(name, recomputes):
    result = run(quick=True, model_path=MODELS / name)
    json.dumps(result)
    assert result["step"]["median_ms"] > 0 and result["step"]["p99_ms"] >= result["step"]["median_ms"]
    assert result["foot_pin_us"] > 0
    assert [k for k in result if k.startswith("recompute_")] == list(recomputes)
    for label in recomputes:
        assert result[label]["frames"] in (result["receptive_field_frames"], 1024)
        assert result[f"speedup_vs_{label}"] > 0
