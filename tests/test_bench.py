"""The benchmark command stays runnable and prints what docs/measurements.md quotes (figures are not judged)."""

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
    assert result["show"]["floor_step_paced_us_median"] > 0 and result["show"]["floor_wake_late_ms_p99"] >= 0
    assert result["machine"]["versions"]["onnxruntime"]


def test_unknown_suite_is_one_clear_line() -> None:
    done = subprocess.run([sys.executable, "-m", "realtime.bench", "--only", "nope"],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "unknown suite" in done.stderr
    with pytest.raises(json.JSONDecodeError):
        json.loads(done.stdout or "x")


def test_click_latency_matching_is_by_time_so_a_lost_frame_costs_one_click() -> None:
    from realtime.show_bench import click_latencies

    clicks = [10.0, 11.0, 12.0, 13.0]
    arrivals = [10.020, 12.030, 13.025]  # the frame of the click at 11 s never arrived
    assert click_latencies(clicks, arrivals, 1.0) == pytest.approx([20.0, 30.0, 25.0])
    assert click_latencies(clicks, [10.9], 1.0) == []  # an arrival before the click is not its frame
