"""The dance benchmark runs on the shipped model and reports both costs (figures are not asserted:
speed is measured by the benchmark, not by tests)."""

from __future__ import annotations

import json

from realtime.dance.bench import run


def test_bench_reports_step_and_recompute_costs():
    result = run(quick=True)
    json.dumps(result)
    assert result["step"]["median_ms"] > 0 and result["step"]["p99_ms"] >= result["step"]["median_ms"]
    for label in ("recompute_receptive_field", "recompute_1024_frames"):
        assert result[label]["frames"] in (result["receptive_field_frames"], 1024)
        assert result[f"speedup_vs_{label}"] > 0
