"""The show end to end: `app.py` as a performer runs it, file replay and live through JACK, and faults."""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf

from realtime.groove import demo_groove, groove_section
from realtime.osc.peer import RecordingPeer
from test_record_audio import probe

REPO = Path(__file__).resolve().parents[1]
APP = REPO / "app.py"


@pytest.fixture(scope="module")
def model() -> Path:
    from realtime.dance import DEFAULT_MODEL

    path = Path(os.environ.get("CHOREO_TEST_MODEL") or DEFAULT_MODEL)
    if not path.is_file():
        pytest.skip(f"no dance model at {path}")
    return path


def wait_for_frames(out: Path, frames: int, timeout: float = 90.0) -> None:
    """Until the running show's report.json counts `frames` (start-up takes seconds on a busy machine)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            if json.loads((out / "report.json").read_text())["frames"] >= frames:
                return
        except (OSError, ValueError, KeyError):
            pass
        time.sleep(0.1)
    raise AssertionError(f"the show did not reach {frames} frames in {timeout} s")


def run_app(*args: str, env: dict | None = None, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(APP), *args], capture_output=True, text=True,
                          timeout=timeout, env=env or os.environ.copy(), cwd=REPO)


@pytest.fixture(scope="module")
def groove_file(tmp_path_factory) -> Path:
    """12 s of the demo groove's drums at a steady 124 BPM."""
    path = tmp_path_factory.mktemp("audio") / "groove.wav"
    audio = groove_section(124.0, 7, 44100, np.random.default_rng(0))[:12 * 44100]
    sf.write(str(path), (0.5 * audio / np.abs(audio).max()).astype(np.float32), 44100)
    return path


def test_version_and_help() -> None:
    done = run_app("--version")
    assert done.returncode == 0 and done.stdout.startswith("choreo ")
    done = run_app("--help")
    for flag in ("--input", "--device", "--list-devices", "--model", "--style", "--fps", "--osc",
                 "--osc-schema", "--control-port", "--window", "--headless", "--record", "--out",
                 "--fast", "--seed", "--foot-pin", "--no-foot-pin", "--config", "--version"):
        assert flag in done.stdout


@pytest.mark.parametrize("args,message", [
    (["--style", "salsa"], "unknown style 'salsa'"),
    (["--input", "/no/such/song.wav"], "audio file not found"),
    (["--model", "/no/such/model.onnx"], "dance model not found"),
    (["--osc", "localhost:99999"], "99999"),
    (["--fps", "0"], "fps"),
    (["--osc-schema", "xml"], "invalid choice"),
    (["--temperature", "5"], "temperature"),
    (["--smoothing", "-1"], "--smoothing"),
    (["--smoothing", "20"], "half the frame rate"),
    (["--accent", "1.5"], "--accent 1.5 must be within"),
])
def test_bad_arguments_are_one_clear_line(args: list[str], message: str, groove_file: Path, model: Path) -> None:
    base = ["--input", str(groove_file), "--fast", "--headless", "--model", str(model), "--control-port", "0"]
    done = run_app(*base, *args)
    assert done.returncode == 2
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert message in lines[-1]
    assert "Traceback" not in done.stderr


def test_bad_config_and_corrupt_model(tmp_path: Path, groove_file: Path, model: Path) -> None:
    config = tmp_path / "show.toml"
    config.write_text("style = 'tango'\nbogus = 1\n")
    done = run_app("--config", str(config))
    assert done.returncode == 2 and "unknown setting 'bogus'" in done.stderr
    config.write_text("foot-pin = 'yes'\n")
    done = run_app("--config", str(config))
    assert done.returncode == 2 and "foot-pin must be true or false" in done.stderr
    config.write_text("style = [unclosed\n")
    done = run_app("--config", str(config))
    assert done.returncode == 2 and "not valid TOML" in done.stderr
    broken = tmp_path / "broken.onnx"
    broken.write_bytes(model.read_bytes()[:1000])
    (tmp_path / "broken.json").write_text(model.with_suffix(".json").read_text())
    done = run_app("--input", str(groove_file), "--fast", "--headless", "--model", str(broken))
    assert done.returncode == 2 and "corrupt dance model" in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1


def test_file_replay_writes_outputs_and_streams_osc(tmp_path: Path, groove_file: Path, model: Path) -> None:
    listener = RecordingPeer()
    config = tmp_path / "show.toml"  # every flag settable in the config file
    config.write_text(f'input = "{groove_file}"\nfast = true\nheadless = true\nstyle = "waltz"\n'
                      f'osc = ["127.0.0.1:{listener.port}"]\ncontrol-port = 0\nmodel = "{model}"\n'
                      f'smoothing = 3.0\naccent = 0.2\nfoot-pin = false\n')
    done = run_app("--config", str(config), "--out", str(tmp_path / "out"))
    listener.close()
    messages = listener.messages()
    assert done.returncode == 0, done.stderr
    poses = np.load(tmp_path / "out" / "poses.npy")
    assert poses.shape == (300, 21, 3) and poses.dtype == np.float32 and np.isfinite(poses).all()
    beats = np.loadtxt(tmp_path / "out" / "beats.txt")
    assert beats.size >= 15 and np.all(np.diff(beats) > 0.3)
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["frames"] == 300 and report["beats"] == beats.size
    assert abs(report["tempo_bpm"] - 124.0) < 2.5
    assert report["style"]["waltz"] == 1.0
    assert report["output_smoothing"] == {"min_cutoff_hz": 3.0}
    assert report["beat_accent"] == {"depth": 0.2}
    assert report["foot_pin"] is None
    frames = [m for m in messages if m.address == "/choreo/frame"]
    assert len(frames) == 300
    pose_messages = [m for m in messages if m.address == "/choreo/pose"]
    np.testing.assert_allclose(np.array(pose_messages[-1].args).reshape(21, 3), poses[-1], atol=1e-6)
    assert {m.args[0] for m in messages if m.address == "/choreo/style"} == {"waltz"}
    bars = [m.args for m in messages if m.address == "/choreo/bar"]  # the show sends the bar too
    beat_count = sum(m.address == "/choreo/beat" for m in messages)
    assert bars and len(bars) <= beat_count
    assert all(1 <= position <= meter and meter in (3, 4) for position, meter in bars)
    assert "danced 300 frames" in done.stdout


def test_same_seed_same_dance(tmp_path: Path, groove_file: Path, model: Path) -> None:
    outs = []
    for run in ("a", "b"):
        done = run_app("--input", str(groove_file), "--fast", "--headless", "--model", str(model),
                       "--osc", "none", "--control-port", "0", "--seed", "3", "--out", str(tmp_path / run))
        assert done.returncode == 0, done.stderr
        outs.append(np.load(tmp_path / run / "poses.npy"))
    np.testing.assert_array_equal(outs[0], outs[1])


def test_motion_flag_picks_captured_or_generated_dance(tmp_path: Path, groove_file: Path, model: Path) -> None:
    """Matched (the default) plays captured clips, switching between them; --motion generated is
    the network's own dance; report.json says which."""
    poses = {}
    for motion in (None, "generated"):
        out = tmp_path / (motion or "default")
        done = run_app("--input", str(groove_file), "--fast", "--headless", "--model", str(model),
                       "--osc", "none", "--control-port", "0", "--out", str(out),
                       *(["--motion", motion] if motion else []))
        assert done.returncode == 0, done.stderr
        report = json.loads((out / "report.json").read_text())
        assert report["motion"] == (motion or "matched")
        assert (report["clip_switches"] is None) == (motion == "generated")
        poses[motion] = np.load(out / "poses.npy")
    assert poses[None].shape == poses["generated"].shape
    assert not np.allclose(poses[None], poses["generated"])
    done = run_app("--input", str(groove_file), "--motion", "drawn")
    assert done.returncode == 2 and "--motion" in done.stderr


def test_interrupted_show_leaves_valid_files(tmp_path: Path, groove_file: Path, model: Path) -> None:
    out = tmp_path / "out"
    process = subprocess.Popen([sys.executable, str(APP), "--input", str(groove_file), "--headless",
                                "--model", str(model), "--osc", "none", "--control-port", "0",
                                "--out", str(out)], cwd=REPO, stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
    wait_for_frames(out, 50)  # paced at real time: about 2 s of dance
    process.send_signal(signal.SIGTERM)
    stdout, stderr = process.communicate(timeout=30)
    assert process.returncode == 143, stderr
    poses = np.load(out / "poses.npy")
    assert 25 <= len(poses) < 300
    report = json.loads((out / "report.json").read_text())
    assert report["frames"] == len(poses) and report["ended"] == "interrupted"
    assert "Traceback" not in stderr and "ended: interrupted" in stdout


def test_bad_samples_do_not_stop_the_show(tmp_path: Path, model: Path) -> None:
    sr = 44100
    audio = demo_groove(sr, 10.0)
    audio[sr:2 * sr] = np.nan
    audio[3 * sr:4 * sr] = np.inf
    audio[5 * sr:6 * sr] = 0.0
    audio[7 * sr:8 * sr] *= 50.0  # hard clipping
    path = tmp_path / "nasty.wav"
    sf.write(str(path), audio, sr, subtype="FLOAT")
    done = run_app("--input", str(path), "--fast", "--headless", "--model", str(model), "--osc", "none",
                   "--control-port", "0", "--out", str(tmp_path / "out"))
    assert done.returncode == 0, done.stderr
    poses = np.load(tmp_path / "out" / "poses.npy")
    assert len(poses) == 250 and np.isfinite(poses).all()
    health = json.loads((tmp_path / "out" / "report.json").read_text())["input_health"]
    assert health["nonfinite_samples"] == 2 * sr and health["clipped_samples"] > 0


def test_control_messages_apply_and_floods_are_counted(tmp_path: Path, groove_file: Path, model: Path) -> None:
    listener = RecordingPeer()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        control_port = probe.getsockname()[1]
    process = subprocess.Popen([sys.executable, str(APP), "--input", str(groove_file), "--headless",
                                "--model", str(model), "--osc", f"127.0.0.1:{listener.port}",
                                "--control-port", str(control_port), "--out", str(tmp_path / "out")],
                               cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    wait_for_frames(tmp_path / "out", 25)
    rng = np.random.default_rng(0)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as flood:
        for _ in range(2000):
            flood.sendto(rng.bytes(int(rng.integers(1, 200))), ("127.0.0.1", control_port))
    time.sleep(0.5)  # the flood is drained (or dropped by the kernel) within a few frames
    subprocess.run(["oscsend", "127.0.0.1", str(control_port), "/choreo/style", "s", "tango"], check=True)
    time.sleep(1.5)
    process.send_signal(signal.SIGINT)
    stdout, stderr = process.communicate(timeout=30)
    listener.close()
    messages = listener.messages()
    assert process.returncode == 130, stderr
    styles = [m.args[0] for m in messages if m.address == "/choreo/style"]
    assert styles[0] != "tango" and styles[-1] == "tango"
    control = json.loads((tmp_path / "out" / "report.json").read_text())["control"]
    assert control["accepted"] == 1
    assert control["malformed"] + control["rate_limited"] + control["kernel_dropped"] >= 1500


def test_osc_peer_absent_is_counted(tmp_path: Path, groove_file: Path, model: Path) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        dead_port = probe.getsockname()[1]  # closed again: nobody listens there
    done = run_app("--input", str(groove_file), "--fast", "--headless", "--model", str(model),
                   "--osc", f"127.0.0.1:{dead_port}", "--control-port", "0", "--out", str(tmp_path / "o"))
    assert done.returncode == 0, done.stderr
    osc = json.loads((tmp_path / "o" / "report.json").read_text())["osc"][0]
    assert osc["packets"] + osc["errors"] >= 300 and osc["refused"] > 0 and osc["no_listener"]
    # One plain line, not error counts that double the frames (each refusal is reported on the next send).
    line = f"OSC 127.0.0.1:{dead_port}: no one is listening there"
    assert [ln.strip() for ln in done.stdout.splitlines() if "OSC" in ln] == [line + " (start the receiver, or --osc none)"]
    assert "refused" not in done.stdout and "errors" not in done.stdout


def test_capture_device_lost_and_back(tmp_path: Path, model: Path) -> None:
    """Kill jackd mid-show and restart it: the show keeps dancing and reconnects by itself."""
    from realtime.jackd import JackServer

    server = JackServer(name=f"choreo-fault-{os.getpid()}")
    server.start()
    out = tmp_path / "out"
    process = subprocess.Popen([sys.executable, str(APP), "--input", "live", "--device", "system",
                                "--headless", "--model", str(model), "--osc", "none",
                                "--control-port", "0", "--out", str(out)],
                               cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               env=server.env())
    try:
        wait_for_frames(out, 50)
        server.stop()
        time.sleep(3.0)
        during = json.loads((out / "report.json").read_text())
        server.start()
        time.sleep(4.0)
    finally:
        process.send_signal(signal.SIGINT)
        stdout, stderr = process.communicate(timeout=30)
        server.stop()
    assert process.returncode == 130, stderr
    report = json.loads((out / "report.json").read_text())
    health = report["input_health"]
    assert health["dropouts"] >= 1 and health["reconnects"] >= 1
    assert report["idle_frames"] > 25  # it kept dancing while the device was gone
    assert report["frames"] > during["frames"] + 50  # and carried on after it came back
    poses = np.load(out / "poses.npy")
    assert np.isfinite(poses).all() and len(poses) == report["frames"]


def test_bare_demo_renders_a_video_without_a_display(tmp_path: Path, model: Path) -> None:
    from realtime.dance import DEFAULT_MODEL

    if model != DEFAULT_MODEL:
        pytest.skip("the bare demo uses the shipped model")
    env = {k: v for k, v in os.environ.items() if k != "DISPLAY"}
    env["JACK_DEFAULT_SERVER"] = "choreo-no-such-server"  # no capture device: the demo groove
    done = subprocess.run([sys.executable, str(APP)], capture_output=True, text=True, timeout=300,
                          env=env, cwd=tmp_path)
    if "live:" in done.stdout:
        pytest.skip("this machine has a capture device, so the bare demo dances live")
    assert done.returncode == 0, done.stderr
    assert "demo groove" in done.stdout and "beats" in done.stdout
    video = tmp_path / "choreo-demo.mp4"
    assert video.stat().st_size > 100_000
    assert re.search(r"Stream #0:\d.*: Audio: aac", probe(video))  # the groove it danced to
