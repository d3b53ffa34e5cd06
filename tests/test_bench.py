"""The benchmark command stays runnable and prints what the README quotes (figures are not judged)."""

import json
import subprocess
import sys

import pytest

HEADLINE = ("frame_cost_us_median", "frame_cost_us_p99", "audio_to_osc_latency_ms_median",
            "audio_to_osc_latency_ms_p99", "replay_realtime_factor", "rss_mb")


def test_quick_bench_prints_one_json_object_with_the_headline_figures(jack_server) -> None:
    done = subprocess.run([sys.executable, "-m", "realtime.bench", "--quick", "--only", "frontend",
                           "--only", "show"], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    result = json.loads(done.stdout)
    for key in HEADLINE:
        assert isinstance(result[key], (int, float)), key
    assert result["show"]["clicks_matched"] >= 5  # the latency is measured, not assumed
    assert result["machine"]["versions"]["onnxruntime"]


def test_unknown_suite_is_one_clear_line() -> None:
    done = subprocess.run([sys.executable, "-m", "realtime.bench", "--only", "nope"],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "unknown suite" in done.stderr
    with pytest.raises(json.JSONDecodeError):
        json.loads(done.stdout or "x")
