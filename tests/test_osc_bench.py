"""The OSC benchmark runs and reports what it claims (figures themselves are not asserted)."""
from realtime.osc.bench import run
from realtime.osc.schema import MAX_PACKET_BYTES, SCHEMAS


def test_quick_bench_reports_every_schema_without_send_errors() -> None:
    result = run(quick=True)
    assert set(result["schemas"]) == {name + suffix for name in SCHEMAS for suffix in ("", "+orientations")}
    for figures in result["schemas"].values():
        assert figures["send_errors"] == 0
        assert 0 < figures["max_packet_bytes"] <= MAX_PACKET_BYTES
        for part in ("encode", "encode_and_send"):
            assert 0 < figures[part]["median_us"] <= figures[part]["p99_us"]
    assert result["control_poll"]["flooded"]["median_us"] > 0
