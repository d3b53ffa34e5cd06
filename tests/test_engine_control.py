"""OSC control into a running engine, through liblo's oscsend and python-osc: the style commands take
the style from the recogniser and `/choreo/style/auto` gives it back; `/choreo/song` restarts its
listening; `/choreo/tempo/half|double|auto` set the metrical level by hand and hand it back."""
from __future__ import annotations

import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from pythonosc.udp_client import SimpleUDPClient

from osc_support import OSCSEND, needs_liblo
from realtime.audio import FileSource
from realtime.dance import DEFAULT_MODEL, DanceRuntime
from realtime.engine import Engine
from realtime.groove import demo_groove_wav
from realtime.osc.control import ControlListener

pytestmark = needs_liblo


class Last:
    """Engine sink: the latest frame."""

    frame = None

    def process(self, frame) -> None:
        self.frame = frame


def advance(engine: Engine, source: FileSource, seconds: float) -> None:
    """Feed the engine `seconds` of audio, block by block as the live loop would."""
    target = engine.stats.frames + round(seconds * engine.fps)
    while engine.stats.frames < target:
        block = source.read(at_least=engine.mel.samples_to_next_frame)
        assert block is not None, "the groove ended before the test did"
        engine.process_block(block)


@pytest.fixture()
def show(tmp_path: Path):
    path = tmp_path / "groove.wav"
    path.write_bytes(demo_groove_wav(44100, 30.0, 5).read())
    listener = ControlListener(port=0)
    last = Last()
    with FileSource(path, block_size=1024) as source:
        engine = Engine(source, DanceRuntime(DEFAULT_MODEL), control=listener, sinks=[last])
        yield engine, source, listener.address[1], last
    listener.close()


def test_style_commands_override_and_auto_hands_back(show) -> None:
    engine, source, port, last = show
    styles = engine.runtime.styles
    advance(engine, source, 8.0)
    assert engine.state.auto
    decided = np.asarray(last.frame.style_weights)
    assert decided.max() > 0.5  # the recogniser has chosen by now (8 s of a steady groove)

    subprocess.run([OSCSEND, "127.0.0.1", str(port), "/choreo/style", "s", "tango"], check=True)
    time.sleep(0.05)
    advance(engine, source, 0.2)
    assert not engine.state.auto and last.frame.style == "tango"
    assert last.frame.style_weights[styles.index("tango")] == 1.0

    subprocess.run([OSCSEND, "127.0.0.1", str(port), "/choreo/style/auto"], check=True)  # no argument
    time.sleep(0.05)
    advance(engine, source, 0.2)
    assert engine.state.auto
    np.testing.assert_allclose(last.frame.style_weights, list(engine.style_blend.values()))
    assert last.frame.style == styles[int(np.argmax(last.frame.style_weights))]

    client = SimpleUDPClient("127.0.0.1", port)
    client.send_message("/choreo/style/weights", [0.0, 0.0, 0.0, 1.0])  # cha-cha rumba tango waltz
    time.sleep(0.05)
    advance(engine, source, 0.2)
    assert not engine.state.auto and last.frame.style == "waltz"
    client.send_message("/choreo/style/auto", 1)  # a button: any argument
    time.sleep(0.05)
    advance(engine, source, 0.2)
    assert engine.state.auto and engine.control.stats.invalid == 0
    subprocess.run([OSCSEND, "127.0.0.1", str(port), "/choreo/style/rumba", "f", "1"], check=True)
    subprocess.run([OSCSEND, "127.0.0.1", str(port), "/choreo/style/auto", "s", "on"], check=True)
    time.sleep(0.05)
    advance(engine, source, 0.2)
    assert engine.state.auto  # in order: the last command wins
    sources = [entry["source"] for entry in engine.stats.style_timeline]
    assert sources[0] == "auto" and "given" in sources and sources[-1] == "auto"


def test_new_song_cue_restarts_listening_without_a_jump(show) -> None:
    """`/choreo/song` (oscsend, no argument): the recogniser forgets what it heard and starts a new
    summary, while the dancer keeps the style it had until the new song decides it."""
    engine, source, port, last = show
    advance(engine, source, 8.0)
    heard = engine.recogniser.features.frames
    before = np.asarray(last.frame.style_weights).copy()
    assert heard > 7 * engine.fps and before.max() > 0.5
    subprocess.run([OSCSEND, "127.0.0.1", str(port), "/choreo/song"], check=True)
    time.sleep(0.05)
    advance(engine, source, 0.2)
    assert engine.stats.songs == 1 and engine.control.stats.invalid == 0
    assert engine.recogniser.features.frames <= round(0.2 * engine.fps)  # listening afresh
    np.testing.assert_array_equal(last.frame.style_weights, before)  # no jump to the blend
    subprocess.run([OSCSEND, "127.0.0.1", str(port), "/choreo/song", "i", "0"], check=True)  # release
    time.sleep(0.05)
    advance(engine, source, 0.2)
    assert engine.stats.songs == 1 and engine.control.stats.released == 1


def test_tempo_half_and_double_by_hand_then_auto(show) -> None:
    """x2 / half from a lighting desk's buttons: the tracker (and the beats on the feed) go to that
    level of the tempo heard and stay; `/choreo/tempo/auto` and `/choreo/song` hand it back."""
    engine, source, port, last = show
    advance(engine, source, 6.0)
    heard = last.frame.bpm
    assert heard > 60.0
    subprocess.run([OSCSEND, "127.0.0.1", str(port), "/choreo/tempo/half"], check=True)
    time.sleep(0.05)
    advance(engine, source, 4.0)
    assert abs(last.frame.bpm / (heard / 2) - 1.0) < 0.03 and engine.stats.tempo_levels == 1
    SimpleUDPClient("127.0.0.1", port).send_message("/choreo/tempo/double", True)
    time.sleep(0.05)
    advance(engine, source, 4.0)
    assert abs(last.frame.bpm / heard - 1.0) < 0.03 and engine.stats.tempo_levels == 2
    subprocess.run([OSCSEND, "127.0.0.1", str(port), "/choreo/tempo/auto"], check=True)
    time.sleep(0.05)
    advance(engine, source, 0.2)
    assert engine.tracker.tempo.preferred is None and engine.stats.tempo_levels == 3
    subprocess.run([OSCSEND, "127.0.0.1", str(port), "/choreo/tempo/half", "T"], check=True)
    subprocess.run([OSCSEND, "127.0.0.1", str(port), "/choreo/song"], check=True)
    time.sleep(0.05)
    advance(engine, source, 0.2)
    assert engine.tracker.tempo.preferred is None  # a new song: the level is the tracker's again
    assert engine.control.stats.invalid == 0 and engine.state.rejected == 0
