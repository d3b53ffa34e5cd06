"""Ableton Link: Choreo against an independent peer (aalink) in a private network namespace.

The show tests run `python -m realtime.link.bench`, the same command docs/stage-sync.md quotes
its figures from; it puts Choreo and the peer in their own network namespace (`unshare -n`), so
nothing leaves the machine. Where namespaces are not allowed they are skipped with the reason.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time

import pytest

from realtime.dance import BeatPhase
from realtime.link import LinkBeat
from realtime.link.bench import private_network_problem
from realtime.osc.control import ControlListener, ControlState

from conftest import REPO

link = pytest.importorskip("link", reason="LinkPython-extern is a dependency: pip install -e .")
FRAME_MS = 40.0  # one video frame at 25 fps: the goal for every beat, as the other peer hears it


def run_bench(scenario: str) -> dict:
    pytest.importorskip("aalink", reason="aalink (the independent peer) is a dev dependency: pip install -e .[dev]")
    problem = private_network_problem()
    if problem:
        pytest.skip(problem)
    done = subprocess.run([sys.executable, "-m", "realtime.link.bench", "--scenario", scenario], cwd=REPO,
                          capture_output=True, text=True, timeout=180)
    assert done.returncode == 0, done.stderr[-2000:]
    return json.loads(done.stdout)[scenario]


def test_following_a_session_beats_land_on_its_grid_and_the_tracker_takes_over():
    result = run_bench("follow")
    for window, bpm in (("at_120_bpm", 120.0), ("at_132_bpm", 132.0)):
        grid = result[window]
        assert grid["choreo_bpm_median"] == pytest.approx(bpm, rel=0.01), window
        assert grid["beats"] >= 5 and abs(grid["beat_offset_ms_median"]) < FRAME_MS / 2, window
        assert grid["beat_offset_ms_max_abs"] < FRAME_MS, window  # every beat, not the median
        assert grid["phase_offset_ms_p95_abs"] < FRAME_MS, window
    # A tempo change reaches Choreo's feed within a few frames (then the period glides).
    assert result["tempo_change_first_seen_ms"] < 5 * FRAME_MS
    # OSC P/link/follow 0: Choreo leads with the tracker's tempo (the session follows it) ...
    off = result["switched_off"]
    assert abs(off["choreo_bpm_median"] - 132.0) > 4 and off["session_bpm_median"] == pytest.approx(
        off["choreo_bpm_median"], rel=0.01)
    # ... and 1 follows the session again, on its grid; neither switch jumps the beat.
    assert result["switched_on"]["beat_offset_ms_max_abs"] < FRAME_MS
    assert result["switch_phase_jump_beats_max"] < 0.1
    # The peer leaves: the tracker drives, at the demo groove's second tempo (128 BPM).
    assert result["peer_gone_choreo_bpm"] == pytest.approx(128.0, rel=0.01)
    clock = result["report_beat_clock"]
    assert clock["drove"] in ("link+tracker", "tracker+link") and clock["peers_max"] == 1
    assert clock["link_frames"] > 250 and clock["tracker_frames"] > 150 and clock["switches"] >= 3
    assert 0 < clock["output_latency_ms"] < FRAME_MS / 2  # what the beats were read ahead by


def test_leading_a_session_its_tempo_is_the_trackers_within_one_percent():
    result = run_bench("lead")
    # Every frame but a few (Link carrying a change of the tracker's tempo to the peer) within 1 %.
    assert result["session_vs_choreo_tempo_pct_median"] < 0.1 and result["frames_over_1pct"] <= 3
    assert result["grid"]["phase_offset_ms_p95_abs"] < FRAME_MS
    assert result["grid"]["session_bpm_median"] == pytest.approx(124.0, rel=0.01)  # the groove, not the peer's 90
    clock = result["report_beat_clock"]
    assert clock["drove"] == "tracker" and clock["tempo_sets"] > 0 and clock["link_frames"] == 0


def _alone() -> "link.Link":
    """A Link instance that is not enabled: its own session, no network at all."""
    return link.Link(120.0)


def test_without_peers_follow_is_the_tracker_exactly():
    stage = LinkBeat(_alone(), follow=True)
    beats = [BeatPhase(k % 12 == 0, (k % 12) / 12, 0.48) for k in range(60)]
    out = []
    for beat in beats:
        out.append(stage.process(beat, 125.0))
        time.sleep(0.002)
    assert out == beats and stage.driver == "tracker"
    assert stage.stats.tracker_frames == 60 and stage.stats.tempo_sets == 0  # following: publishes nothing


def test_leading_sets_the_session_tempo_and_moves_its_grid_onto_the_heard_beat():
    session = _alone()
    stage = LinkBeat(session, follow=False)
    heard = BeatPhase(False, 0.3, 60 / 126.0)
    assert stage.process(heard, 126.0) is heard  # the dance keeps the tracker's beat
    state = session.captureAppSessionState()
    now = session.clock().micros()
    assert state.tempo() == pytest.approx(126.0)
    assert state.beatAtTime(now, 4.0) % 1.0 == pytest.approx(0.3, abs=0.02)
    assert stage.stats.tempo_sets == 1 and stage.stats.grid_moves == 1


def test_a_frame_is_read_as_of_when_it_leaves():
    """The start-to-send time of beat frames is measured and the next frames are read that much
    later (at most half a frame): leading, the session's grid is moved onto the heard beat at the
    moment the frame leaves."""
    session = _alone()
    stage = LinkBeat(session, follow=False)
    period = 60 / 126.0
    stage.process(BeatPhase(True, 0.0, period), 126.0)
    time.sleep(0.012)  # a dear beat frame: its outputs leave 12 ms after it was started
    stage.sent()
    assert 12_000 <= stage.latency_us <= 20_000
    latency = stage.latency_us
    stage.process(BeatPhase(False, 0.1, period), 126.0)  # a frame without a beat keeps the latency
    stage.sent()
    assert stage.latency_us == latency and stage.report()["output_latency_ms"] >= 12
    heard = BeatPhase(False, 0.5, period)
    started = session.clock().micros()
    stage.process(heard, 126.0)
    state = session.captureAppSessionState()
    # At the frame's start the session is a latency's worth of beats short of the heard phase.
    at_start = state.beatAtTime(started, 4.0) % 1.0
    assert at_start == pytest.approx(0.5 - latency * 1e-6 / period, abs=0.01)
    assert state.beatAtTime(started + latency, 4.0) % 1.0 == pytest.approx(0.5, abs=0.01)
    for _ in range(3):  # a stalling machine: the latency read ahead stops at half a frame
        stage.process(BeatPhase(True, 0.0, period), 126.0)
        time.sleep(0.05)
        stage.sent()
    assert stage.latency_us == 20_000


@pytest.mark.parametrize("sender", ["oscsend", "python-osc"])
def test_the_control_port_switches_clocks(sender):
    from pythonosc.udp_client import SimpleUDPClient

    if sender == "oscsend" and shutil.which("oscsend") is None:
        pytest.skip("liblo-tools not installed (apt-get install liblo-tools)")
    sent = [("T", True), ("F", False), ("i", 1), ("f", 0.2), ("s", "on")]
    with ControlListener(port=0) as listener:
        host, port = listener.address
        for tags, value in sent:
            if sender == "oscsend":
                args = [] if tags in "TF" else [str(value)]
                subprocess.run(["oscsend", host, str(port), "/choreo/link/follow", tags, *args], check=True)
            else:
                SimpleUDPClient(host, port).send_message("/choreo/link/follow", value)
        time.sleep(0.05)
        commands = listener.poll()
        assert [(c.kind, c.value) for c in commands] == [("link_follow", v) for v in (True, False, True, False)]
        assert listener.stats.invalid == 1  # a string is not a switch
    state = ControlState()
    state.update(commands[:1])
    assert state.link_follow is True


def test_link_refuses_an_unpaced_show_in_one_line():
    done = subprocess.run([sys.executable, "app.py", "--input", "demo", "--duration", "2", "--fast",
                           "--headless", "--osc", "none", "--control-port", "0", "--link"],
                          cwd=REPO, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and "real-time pace" in done.stderr
