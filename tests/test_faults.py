"""Bad input and faults, through the real app in a subprocess: the exit status, one `choreo: error:`
line and no traceback, an earlier show's `--out` left exactly as it was, outputs consistent on disk."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf

from realtime.groove import groove_section

REPO = Path(__file__).resolve().parents[1]
APP = REPO / "app.py"
HEADER_BYTES = 128
FRAME_BYTES = 21 * 3 * 4
FAST = ["--fast", "--headless", "--osc", "none", "--control-port", "0"]


@pytest.fixture(scope="module")
def model() -> Path:
    from realtime.dance import DEFAULT_MODEL

    path = Path(os.environ.get("CHOREO_TEST_MODEL") or DEFAULT_MODEL)
    if not path.is_file():
        pytest.skip(f"no dance model at {path}")
    return path


@pytest.fixture(scope="module")
def song(tmp_path_factory) -> Path:
    """12 s of the groove's drums at 124 BPM, 44.1 kHz stereo."""
    path = tmp_path_factory.mktemp("audio") / "song.wav"
    audio = groove_section(124.0, 7, 44100, np.random.default_rng(0))[:12 * 44100]
    audio = (0.5 * audio / np.abs(audio).max()).astype(np.float32)
    sf.write(str(path), np.stack([audio, audio], axis=1), 44100)
    return path


def run_app(*args: str, env: dict | None = None, timeout: float = 120, cwd: Path = REPO) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(APP), *args], capture_output=True, text=True,
                          timeout=timeout, env=env or os.environ.copy(), cwd=cwd)


def start_app(*args: str, env: dict | None = None) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, str(APP), *args], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env or os.environ.copy())


def error_lines(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if line.startswith("choreo: error:")]


def assert_one_error(done: subprocess.CompletedProcess, message: str) -> None:
    assert done.returncode == 2, done.stderr
    assert "Traceback" not in done.stderr, done.stderr
    lines = error_lines(done.stderr)
    assert len(lines) == 1 and message in lines[0], done.stderr


def assert_consistent(out: Path, fps: int = 25) -> np.ndarray:
    """The .npy header counts exactly the frames on disk; no beat lies after the last frame."""
    poses = np.load(out / "poses.npy")
    assert (out / "poses.npy").stat().st_size == HEADER_BYTES + len(poses) * FRAME_BYTES
    if (out / "beats.txt").stat().st_size:
        beats = np.loadtxt(out / "beats.txt", ndmin=1)
        assert beats.max() <= (len(poses) - 1) / fps + 1e-6
    report = json.loads((out / "report.json").read_text())
    assert report["poses_frames"] == len(poses)
    return poses


@pytest.fixture(scope="module")
def earlier_show(tmp_path_factory, song: Path, model: Path) -> dict[str, bytes]:
    """The files a finished show left in its --out folder."""
    out = tmp_path_factory.mktemp("earlier") / "out"
    done = run_app("--input", str(song), "--duration", "2", "--model", str(model), *FAST, "--out", str(out))
    assert done.returncode == 0, done.stderr
    return {path.name: path.read_bytes() for path in out.iterdir()}


def restore(files: dict[str, bytes], out: Path) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    for name, data in files.items():
        (out / name).write_bytes(data)
    return out


def unchanged(files: dict[str, bytes], out: Path) -> bool:
    return {path.name: path.read_bytes() for path in out.iterdir()} == files


def _write_config(path: Path, text: str) -> list[str]:
    path.write_text(text)
    return ["--config", str(path)]


# (flags, a part of the one error line); {tmp} is the test's folder
BAD_STARTS = [
    (["--control-port", "70000"], "--control-port 70000 must be 0 (off) or a port 1..65535"),
    (["--control-port", "-1"], "--control-port -1"),
    (["--style", "salsa"], "unknown style 'salsa'"),
    (["--style", "tango=-1"], "style weights must be finite"),
    (["--duration", "nan"], "--duration nan must be a number of seconds above 0"),
    (["--duration", "-1"], "--duration -1 must be"),
    (["--duration", "0"], "--duration 0 must be"),
    (["--sample-rate", "0"], "--sample-rate 0"),
    (["--fps", "0"], "--fps 0"),
    (["--osc", "localhost:99999"], "port must be a number 1..65535"),
    (["--osc", "no-such-host.invalid:9000"], "cannot resolve host"),
    (["--model", "/no/such/model.onnx"], "dance model not found"),
    (["--input", "/no/such/song.wav"], "audio file not found"),
    (["--record", "/no/such/folder/show.mp4"], "the folder /no/such/folder does not exist"),
    (["--record", "{tmp}/show.avi"], "must be an .mp4 or .mov file"),
    (["--record", "{tmp}/a-folder.mp4"], "is a folder"),
    (["--window"], "window"),  # no display in this test's environment
    (["config:osc = 5"], "osc must be \"HOST:PORT\" or a list of them"),
    (["config:osc = [1]"], "osc must be"),
    (["config:out = 5"], "out must be a string"),
    (["config:fps = true"], "fps must be a whole number"),
    (["config:fps = 2.5"], "fps must be a whole number"),
    (["config:duration = 'x'"], "duration must be a number"),
    (["config:headless = 1"], "headless must be true or false"),
    (["config:style = 3"], "style must be a string"),
]


@pytest.mark.parametrize("flags,message", BAD_STARTS, ids=[" ".join(f) for f, _ in BAD_STARTS])
def test_a_bad_start_is_one_line_and_leaves_the_earlier_show(flags: list[str], message: str, tmp_path: Path,
                                                             song: Path, model: Path,
                                                             earlier_show: dict[str, bytes]) -> None:
    out = restore(earlier_show, tmp_path / "out")
    (tmp_path / "a-folder.mp4").mkdir()
    if flags[0].startswith("config:"):
        flags = _write_config(tmp_path / "show.toml", flags[0].removeprefix("config:") + "\n")
    flags = [flag.replace("{tmp}", str(tmp_path)) for flag in flags]
    env = {k: v for k, v in os.environ.items() if k != "DISPLAY"}
    base = ["--input", str(song), "--fast", "--headless", "--model", str(model), "--osc", "none",
            "--control-port", "0"]
    if "--window" in flags:
        base.remove("--headless")
    done = run_app(*base, *flags, "--out", str(out), env=env)
    assert_one_error(done, message)
    assert unchanged(earlier_show, out)


def test_a_busy_control_port_leaves_the_earlier_show(tmp_path: Path, song: Path, model: Path,
                                                     earlier_show: dict[str, bytes]) -> None:
    out = restore(earlier_show, tmp_path / "out")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
        busy.bind(("127.0.0.1", 0))
        port = busy.getsockname()[1]
        done = run_app("--input", str(song), "--fast", "--headless", "--model", str(model), "--osc", "none",
                       "--control-port", str(port), "--out", str(out))
    assert_one_error(done, f"cannot listen for OSC control on 127.0.0.1:{port}")
    assert unchanged(earlier_show, out)


def test_too_low_a_sample_rate_names_the_minimum(tmp_path: Path, model: Path) -> None:
    path = tmp_path / "phone.wav"
    sf.write(str(path), 0.3 * np.sin(np.arange(8000 * 3) * 0.3).astype(np.float32), 8000)
    done = run_app("--input", str(path), "--model", str(model), *FAST)
    assert_one_error(done, "phone.wav is sampled at 8000 Hz: Choreo needs at least 16000 Hz")


def test_out_that_is_a_file_or_unwritable(tmp_path: Path, song: Path, model: Path) -> None:
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("keep me")
    done = run_app("--input", str(song), "--model", str(model), *FAST, "--out", str(blocker))
    assert_one_error(done, f"cannot use {blocker} as the output folder (--out)")
    assert blocker.read_text() == "keep me"
    done = run_app("--input", str(song), "--model", str(model), *FAST, "--out", "/proc/choreo-out")
    assert_one_error(done, "/proc/choreo-out")


def test_two_shows_never_share_an_out_folder(tmp_path: Path, song: Path, model: Path) -> None:
    out = tmp_path / "out"
    first = start_app("--input", str(song), "--headless", "--duration", "5", "--model", str(model),
                      "--osc", "none", "--control-port", "0", "--out", str(out))
    try:
        deadline = time.monotonic() + 60
        while not (out / "report.json").exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        second = run_app("--input", str(song), "--model", str(model), *FAST, "--out", str(out))
        assert_one_error(second, "is the output folder of another show that is running")
    finally:
        stdout, stderr = first.communicate(timeout=60)
    assert first.returncode == 0, stderr
    poses = assert_consistent(out)
    assert len(poses) == 125  # the first show's 5 s, nothing of the second
    assert json.loads((out / "report.json").read_text())["ended"] == "finished"
    # and once it is over, the folder is free again
    again = run_app("--input", str(song), "--duration", "1", "--model", str(model), *FAST, "--out", str(out))
    assert again.returncode == 0, again.stderr
    assert len(assert_consistent(out)) == 25


@pytest.mark.parametrize("delay", [0.2, 0.7, 1.5])
def test_ctrl_c_while_starting_is_quiet(delay: float, tmp_path: Path, song: Path, model: Path,
                                        earlier_show: dict[str, bytes]) -> None:
    out = restore(earlier_show, tmp_path / "out")
    process = start_app("--input", str(song), "--headless", "--model", str(model), "--osc", "none",
                        "--control-port", "0", "--out", str(out))
    time.sleep(delay)
    process.send_signal(signal.SIGINT)
    stdout, stderr = process.communicate(timeout=60)
    assert process.returncode == 130, stderr
    assert "Traceback" not in stderr and not error_lines(stderr)
    if unchanged(earlier_show, out):
        assert "choreo: interrupted" in stderr  # stopped before the show began: nothing written
    else:  # the show had begun: what it danced, consistently, and how it ended
        assert_consistent(out)
        assert json.loads((out / "report.json").read_text())["ended"] == "interrupted"


def test_a_read_error_mid_file_keeps_what_was_danced(tmp_path: Path, song: Path, model: Path) -> None:
    flac = tmp_path / "song.flac"
    sf.write(str(flac), sf.read(str(song), dtype="float32")[0], 44100)
    cut = tmp_path / "cut.flac"
    cut.write_bytes(flac.read_bytes()[:flac.stat().st_size // 2])
    out = tmp_path / "out"
    done = run_app("--input", str(cut), "--model", str(model), *FAST, "--out", str(out))
    assert_one_error(done, f"{cut}: the audio stopped decoding at ")
    assert "of 12.00 s" in done.stderr and "ended: error" in done.stdout
    poses = assert_consistent(out)
    report = json.loads((out / "report.json").read_text())
    assert report["ended"] == "error" and "stopped decoding" in report["error"]
    assert 25 < len(poses) == report["frames"] < 300


@pytest.mark.parametrize("fmt", ["wav", "ogg", "mp3"])
def test_a_cut_file_dances_what_it_holds_with_one_warning(fmt: str, tmp_path: Path, song: Path,
                                                          model: Path) -> None:
    audio, sr = sf.read(str(song), dtype="float32")
    path = tmp_path / f"song.{fmt}"
    if fmt == "mp3":
        import imageio_ffmpeg

        subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-loglevel", "error", "-i", str(song), "-c:a",
                        "libmp3lame", "-q:a", "2", str(path)], check=True)
    else:
        sf.write(str(path), audio, sr)
    cut = tmp_path / f"cut.{fmt}"
    cut.write_bytes(path.read_bytes()[:path.stat().st_size // 2])
    out = tmp_path / "out"
    done = run_app("--input", str(cut), "--model", str(model), *FAST, "--out", str(out))
    assert done.returncode == 0, done.stderr
    warnings = [line for line in done.stderr.splitlines() if line.startswith("choreo: warning:")]
    assert len(warnings) == 1 and "Traceback" not in done.stderr
    poses = assert_consistent(out)
    assert f"{cut}" in warnings[0] and 50 < len(poses) < 250
    if fmt != "ogg":
        assert "truncated" in warnings[0] and "12.00 s" in warnings[0]


def test_duration_applies_to_a_file(tmp_path: Path, song: Path, model: Path) -> None:
    done = run_app("--input", str(song), "--duration", "1", "--model", str(model), *FAST,
                   "--out", str(tmp_path / "out"))
    assert done.returncode == 0, done.stderr
    assert len(assert_consistent(tmp_path / "out")) == 25


def test_fast_replay_reports_its_own_figures(tmp_path: Path, song: Path, model: Path) -> None:
    done = run_app("--input", str(song), "--duration", "4", "--model", str(model), *FAST,
                   "--out", str(tmp_path / "out"))
    assert done.returncode == 0, done.stderr
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["pace"] == "as fast as it goes" and report["realtime_factor"] > 1
    assert "deadline_misses" not in report and "latency_ms_bound" not in report
    assert "replayed as fast as it goes: 100 frames in" in done.stdout and "x real time" in done.stdout
    assert "deadline" not in done.stdout and "latency" not in done.stdout


def test_disk_full_stops_cleanly_with_the_path(tmp_path: Path, song: Path, model: Path) -> None:
    """A 64 KiB tmpfs holds about 230 frames of poses (needs root to mount)."""
    disk = tmp_path / "disk"
    disk.mkdir()
    if os.geteuid() != 0 or subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(disk)],
                                           capture_output=True).returncode != 0:
        pytest.skip("mounting a small tmpfs needs root")
    try:
        out = disk / "out"
        done = run_app("--input", str(song), "--model", str(model), *FAST, "--out", str(out))
        assert_one_error(done, f"cannot write {out / 'poses.npy'}: No space left on device")
        poses = assert_consistent(out)
        report = json.loads((out / "report.json").read_text())
        assert report["ended"] == "error" and "No space left" in report["error"]
        assert 25 <= len(poses) < 300 and not (out / "report.json.tmp").exists()
    finally:
        subprocess.run(["umount", str(disk)], check=True)


def test_a_video_that_cannot_be_written_at_the_end(tmp_path: Path, song: Path, model: Path) -> None:
    """The --record folder vanishes during the show: the render fails, the summary still comes."""
    folder = tmp_path / "videos"
    folder.mkdir()
    env = {k: v for k, v in os.environ.items() if k != "DISPLAY"}  # no window, paced: time to remove it
    process = start_app("--input", str(song), "--duration", "3", "--model", str(model), "--osc", "none",
                        "--control-port", "0", "--record", str(folder / "show.mp4"),
                        "--out", str(tmp_path / "out"), env=env)
    deadline = time.monotonic() + 60
    while not (tmp_path / "out" / "report.json").exists() and time.monotonic() < deadline:
        time.sleep(0.05)  # until the show runs (its checks passed)
    folder.rmdir()
    stdout, stderr = process.communicate(timeout=120)
    assert process.returncode == 2, stderr
    assert "Traceback" not in stderr and len(error_lines(stderr)) == 1
    assert f"--record {folder / 'show.mp4'}: ffmpeg failed: " in error_lines(stderr)[0]
    assert "No such file or directory" in error_lines(stderr)[0]
    assert "danced 75 frames" in stdout and "video:" not in stdout
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["ended"] == "error" and "--record" in report["error"]


def test_list_devices_with_none_says_what_to_check() -> None:
    env = {**os.environ, "JACK_DEFAULT_SERVER": "choreo-no-such-server"}
    devices = subprocess.run([sys.executable, "-m", "realtime.capture", "--list"], capture_output=True,
                             text=True, env={**env, "JACK_NO_START_SERVER": "1"}, timeout=60)
    if devices.returncode != 0 or json.loads(devices.stdout):
        pytest.skip("this machine has a capture device without JACK")
    done = run_app("--list-devices", env=env)
    assert done.returncode == 0 and "Traceback" not in done.stderr
    assert done.stdout.startswith("no audio capture device found: check")


def _osc(address: str, tags: str, *args: bytes) -> bytes:
    def pad(data: bytes) -> bytes:
        return data + b"\0" * (4 - len(data) % 4)
    return pad(address.encode()) + pad(("," + tags).encode()) + b"".join(args)


def _bundle(*elements: bytes) -> bytes:
    body = b"".join(len(e).to_bytes(4, "big") + e for e in elements)
    return b"#bundle\0" + (1).to_bytes(8, "big") + body


def test_control_fuzz_through_the_running_show(tmp_path: Path, song: Path, model: Path) -> None:
    """Garbage, truncated, oversized, deeply nested bundles, NaN and inf, a flood: the show keeps
    dancing, applies nothing of it, and still obeys the valid message that follows."""
    import struct

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    out = tmp_path / "out"
    process = start_app("--input", str(song), "--headless", "--model", str(model), "--osc", "none",
                        "--style", "waltz", "--control-port", str(port), "--out", str(out))
    rng = np.random.default_rng(1)
    energy = _osc("/choreo/energy", "f", struct.pack(">f", 0.5))
    nested = energy
    for _ in range(40):
        nested = _bundle(nested)
    corpus = [
        b"", b"\0", b"/choreo", b"#bundle", b"#bundle\0" + b"\xff" * 8 + b"\x7f\xff\xff\xff",
        energy[:-3], energy[:9],  # truncated
        b"/choreo/style\0\0\0,s\0\0" + b"x" * 9000,  # oversized
        nested,  # nested 40 deep
        _osc("/choreo/energy", "f", struct.pack(">f", float("nan"))),
        _osc("/choreo/energy", "f", struct.pack(">f", float("inf"))),
        _osc("/choreo/energy", "d", struct.pack(">d", 1e308)),
        _osc("/choreo/style", "s", b"salsa\0\0\0"),
        _osc("/choreo/style", "i", struct.pack(">i", 3)),
        _osc("/choreo/seed", "i", struct.pack(">i", -5)),
        _osc("/choreo/nope", ""),
    ]
    try:
        time.sleep(3.0)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sender:
            for packet in corpus:
                sender.sendto(packet, ("127.0.0.1", port))
            for _ in range(20000):
                sender.sendto(rng.bytes(int(rng.integers(1, 300))), ("127.0.0.1", port))
            time.sleep(1.0)
            sender.sendto(_osc("/choreo/style", "s", b"tango\0\0\0"), ("127.0.0.1", port))
        time.sleep(1.5)
    finally:
        process.send_signal(signal.SIGINT)
        stdout, stderr = process.communicate(timeout=60)
    assert process.returncode == 130, stderr
    assert "Traceback" not in stderr and not error_lines(stderr)
    poses = assert_consistent(out)
    assert np.isfinite(poses).all() and len(poses) > 100
    report = json.loads((out / "report.json").read_text())
    assert report["ended"] == "interrupted"
    assert report["style"]["tango"] == 1.0
    control = report["control"]
    assert control["accepted"] in (1, 2)  # tango, and the energy inside the nested bundle if it was read
    assert control["malformed"] + control["invalid"] + control["unknown"] >= 10
    assert control["datagrams"] + control["kernel_dropped"] >= 10000
