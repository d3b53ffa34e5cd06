"""mp4 export (decoded back with the bundled ffmpeg), PNG snapshots and the command line."""
from __future__ import annotations

import re
import subprocess
import sys

import imageio_ffmpeg
import numpy as np
import pytest
import soundfile

from conftest import REPO, shared_path
from realtime.render.export import render_poses, write_png
from realtime.render.synthetic import synthetic_dance

FFMPEG = imageio_ffmpeg.get_ffmpeg_exe()


def probe(path) -> str:
    """ffmpeg's description of a media file (it exits 1 without an output; the text is on stderr)."""
    return subprocess.run([FFMPEG, "-hide_banner", "-i", str(path)], capture_output=True, text=True).stderr


def duration_s(info: str) -> float:
    hours, minutes, seconds = re.search(r"Duration: (\d+):(\d+):([\d.]+)", info).groups()
    return int(hours) * 3600 + int(minutes) * 60 + float(seconds)


def decode_rgb(path, size) -> np.ndarray:
    raw = subprocess.run([FFMPEG, "-v", "error", "-i", str(path), "-f", "rawvideo", "-pix_fmt", "rgb24", "-"],
                         capture_output=True, check=True).stdout
    width, height = size
    assert len(raw) % (width * height * 3) == 0
    return np.frombuffer(raw, np.uint8).reshape(-1, height, width, 3)


def test_png_round_trips_through_ffmpeg(tmp_path):
    image = np.random.default_rng(1).integers(0, 256, size=(7, 5, 3), dtype=np.uint8)
    write_png(tmp_path / "noise.png", image)
    np.testing.assert_array_equal(decode_rgb(tmp_path / "noise.png", (5, 7))[0], image)


def test_mp4_has_the_frames_duration_and_song(tmp_path):
    poses = synthetic_dance(50)                       # 2.0 s at 25 fps
    sample_rate = 22050
    tone = 0.3 * np.sin(2 * np.pi * 440 * np.arange(3 * sample_rate) / sample_rate)  # longer than the dance
    soundfile.write(tmp_path / "song.wav", tone.astype(np.float32), sample_rate)
    out = tmp_path / "dance.mp4"
    frames = render_poses(poses, size=(160, 96), fps=30, beats=[0.5, 1.0], audio=tmp_path / "song.wav",
                          out=out, progress=False)
    assert frames == 60
    info = probe(out)
    assert re.search(r"Stream #0:\d.*Video: h264", info) and re.search(r"Stream #0:\d.*Audio: aac", info), info
    assert duration_s(info) == pytest.approx(2.0, abs=0.05)
    video = decode_rgb(out, (160, 96))
    assert len(video) == 60
    assert video[30].std() > 5 and not np.array_equal(video[0], video[45])   # a dancer that moves


def test_mp4_of_a_real_dance_with_its_song(tmp_path):
    poses = np.load(shared_path("data", "tang2018", "motion", "W_1.npy"))[:75]
    out = tmp_path / "w1.mp4"
    render_poses(poses, size=(192, 108), fps=25, audio=shared_path("data", "tang2018", "audio", "W_1.ogg"),
                 out=out, progress=False)
    info = probe(out)
    assert "Audio: aac" in info and duration_s(info) == pytest.approx(3.0, abs=0.05)
    assert len(decode_rgb(out, (192, 108))) == 75


def run_cli(*args, cwd=REPO):
    return subprocess.run([sys.executable, "-m", "realtime.render", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=120)


def test_cli_writes_a_png_snapshot(tmp_path):
    np.save(tmp_path / "poses.npy", synthetic_dance(40))
    (tmp_path / "beats.txt").write_text("0.0\n# comment\n\n0.8\n")
    result = run_cli(tmp_path / "poses.npy", "--beats", tmp_path / "beats.txt", "--png", tmp_path / "f.png",
                     "--size", "200x120", "--png-at", "0.8")
    assert result.returncode == 0, result.stderr
    assert decode_rgb(tmp_path / "f.png", (200, 120)).shape == (1, 120, 200, 3)


@pytest.mark.parametrize("problem", ["missing", "shape", "nan", "odd_size", "bad_beats", "nothing"])
def test_cli_bad_input_gives_one_error_line(tmp_path, problem):
    good = tmp_path / "good.npy"
    np.save(good, synthetic_dance(10))
    args = [good, "--out", tmp_path / "x.mp4"]
    if problem == "missing":
        args[0] = tmp_path / "absent.npy"
    elif problem == "shape":
        np.save(tmp_path / "flat.npy", np.zeros((10, 63), np.float32))
        args[0] = tmp_path / "flat.npy"
    elif problem == "nan":
        poses = synthetic_dance(10)
        poses[7, 2, 1] = np.nan
        np.save(tmp_path / "nan.npy", poses)
        args[0] = tmp_path / "nan.npy"
    elif problem == "odd_size":
        args += ["--size", "101x100"]
    elif problem == "bad_beats":
        (tmp_path / "beats.txt").write_text("0.5\nsoon\n")
        args += ["--beats", tmp_path / "beats.txt"]
    elif problem == "nothing":
        args = [good]
    result = run_cli(*args)
    assert result.returncode != 0
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "error" in lines[0], result.stderr
    assert not (tmp_path / "x.mp4").exists()
    expected = {"missing": "not found", "shape": "(10, 63)", "nan": "frame 7", "odd_size": "even",
                "bad_beats": ":2:", "nothing": "nothing to do"}[problem]
    assert expected in lines[0]
