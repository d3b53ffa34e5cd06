"""The file source: every format, any channel count and rate, and the bad inputs."""

from pathlib import Path

import numpy as np
import pytest
import soundfile as sf

from realtime.audio import AudioInputError, FileSource
from realtime.mel import MelConfig, StreamingMel, mel_frames


def _tone(sr: int, seconds: float, channels: int) -> np.ndarray:
    t = np.arange(int(sr * seconds)) / sr
    left = 0.4 * np.sin(2 * np.pi * 330 * t)
    cols = [left] + [0.2 * np.sin(2 * np.pi * 550 * t)] * (channels - 1)
    return np.stack(cols, axis=1).astype(np.float32)


def _encode_mp3(audio: np.ndarray, sr: int, path: Path, quality: str = "2") -> None:
    """Encode with ffmpeg/LAME (VBR at `quality`, 0 best .. 9 smallest)."""
    import subprocess

    import imageio_ffmpeg

    wav = path.with_suffix(".wav")
    sf.write(str(wav), audio, sr)
    subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-loglevel", "error", "-y", "-i", str(wav),
                    "-c:a", "libmp3lame", "-q:a", quality, str(path)], check=True)


def _drain(source: FileSource) -> list:
    blocks = []
    while (block := source.read()) is not None:
        blocks.append(block)
    return blocks


@pytest.mark.parametrize("fmt", ["wav", "flac", "ogg", "mp3"])
@pytest.mark.parametrize("sr,channels", [(44100, 2), (48000, 1), (22050, 6)])
def test_formats_channels_rates(tmp_path: Path, fmt: str, sr: int, channels: int) -> None:
    audio = _tone(sr, 1.5, channels)
    path = tmp_path / f"clip.{fmt}"
    if fmt == "mp3" and channels > 2:
        pytest.skip("MPEG layer III holds at most 2 channels")
    if fmt == "mp3":
        _encode_mp3(audio, sr, path)  # see _encode_mp3: how real mp3s are made
    else:
        sf.write(str(path), audio, sr)
    expected, _ = sf.read(str(path), dtype="float32", always_2d=True)
    with FileSource(path, block_size=1000) as source:
        assert source.sample_rate == sr
        blocks = _drain(source)
        assert source.finished
    mono = np.concatenate([b.samples for b in blocks])
    assert mono.dtype == np.float32
    # mp3 streams through ffmpeg's decoder; the reference is libsndfile's (another decoder of the
    # same standard, reading the whole file at once): they agree to a few 1e-6.
    np.testing.assert_allclose(mono, expected.mean(axis=1), atol=1e-5 if fmt == "mp3" else 1e-6)
    # Sample clock: contiguous, starting at 0.
    assert blocks[0].start == 0
    assert all(a.end == b.start for a, b in zip(blocks, blocks[1:]))
    assert source.read() is None


def test_file_mel_equals_training_features(tmp_path: Path) -> None:
    """The file path through blocks gives exactly the training features."""
    sr = 44100
    audio = _tone(sr, 2.0, 1)[:, 0]
    path = tmp_path / "clip.wav"
    sf.write(str(path), audio, sr, subtype="FLOAT")
    mel = StreamingMel(MelConfig(sr))
    with FileSource(path, block_size=777) as source:
        frames = np.concatenate([mel.process(b.samples) for b in _drain(source)])
    np.testing.assert_allclose(frames, mel_frames(audio, sr), atol=1e-5)


def test_realtime_pacing(tmp_path: Path) -> None:
    import time

    sr = 8000
    path = tmp_path / "half_second.wav"
    sf.write(str(path), np.zeros(sr // 2, np.float32), sr)
    start = time.monotonic()
    with FileSource(path, block_size=400, realtime=True) as source:
        _drain(source)
    assert time.monotonic() - start >= 0.45


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(AudioInputError, match="not found"):
        FileSource(tmp_path / "nope.wav")


def test_malformed_file(tmp_path: Path) -> None:
    path = tmp_path / "garbage.wav"
    path.write_bytes(b"RIFF\x00\x00\x00\x00WAVEthis is not audio" * 10)
    with pytest.raises(AudioInputError, match="cannot read audio file") as err:
        FileSource(path)
    assert "\n" not in str(err.value)


def test_empty_file(tmp_path: Path) -> None:
    path = tmp_path / "empty.wav"
    sf.write(str(path), np.zeros((0, 1), np.float32), 44100)
    with pytest.raises(AudioInputError, match="empty"):
        FileSource(path)


def test_nonfinite_silence_and_clipping_are_counted(tmp_path: Path) -> None:
    sr = 8000
    audio = np.zeros(sr, np.float32)
    audio[100:110] = np.nan
    audio[200:205] = np.inf
    audio[4000:4100] = 1.0  # clipped
    audio[5000:] = 0.3 * np.sin(np.arange(sr - 5000, dtype=np.float32))
    path = tmp_path / "bad_samples.wav"
    sf.write(str(path), audio, sr, subtype="FLOAT")
    with FileSource(path, block_size=1000) as source:
        blocks = _drain(source)
        health = source.health
    mono = np.concatenate([b.samples for b in blocks])
    assert np.all(np.isfinite(mono))
    assert health.nonfinite_samples == 15
    assert health.clipped_samples == 100
    assert health.silent_blocks == 4  # samples 0..3999: silence, NaN/inf included once zeroed
    # Frames computed from it are finite: nothing downstream sees NaN.
    assert np.all(np.isfinite(mel_frames(mono, sr)))


def test_vbr_mp3_streams_right(tmp_path: Path) -> None:
    """A small-VBR mp3 that libsndfile 1.2.2 decodes wrongly when read in chunks (so it cannot be
    streamed through it) comes out of the file source as the whole-file decode, block by block."""
    sr = 44100
    t = np.arange(sr * 6) / sr
    rng = np.random.default_rng(0)
    audio = 0.4 * np.sin(2 * np.pi * 330 * t) * (1 + np.sin(t)) + 0.1 * rng.standard_normal(t.size) * (t % 1 < 0.1)
    path = tmp_path / "vbr.mp3"
    _encode_mp3(audio.astype(np.float32)[:, None], sr, path, quality="9")
    whole, _ = sf.read(str(path), dtype="float32")
    with sf.SoundFile(str(path)) as file:
        chunked = np.concatenate([file.read(4096, dtype="float32") for _ in range(whole.size // 4096 + 1)])
    assert np.abs(chunked - whole).max() > 0.1  # the libsndfile bug this works around
    with FileSource(path, block_size=4096) as source:
        mono = np.concatenate([b.samples for b in _drain(source)])
    np.testing.assert_allclose(mono, whole, atol=1e-5)


def _cut(path: Path, fraction: float = 0.5) -> Path:
    cut = path.with_name("cut" + path.suffix)
    data = path.read_bytes()
    cut.write_bytes(data[:int(len(data) * fraction)])
    return cut


@pytest.mark.parametrize("fmt", ["wav", "ogg", "mp3"])
def test_truncated_file_dances_what_it_holds_with_a_warning(tmp_path: Path, fmt: str) -> None:
    sr = 22050
    noise = 0.1 * np.random.default_rng(0).standard_normal((8 * sr, 1))  # many Ogg pages
    audio = (_tone(sr, 8.0, 1) + noise).astype(np.float32)
    path = tmp_path / f"song.{fmt}"
    if fmt == "mp3":
        _encode_mp3(audio, sr, path)
    else:
        sf.write(str(path), audio, sr)
    with FileSource(path, block_size=4096) as source:
        _drain(source)
        assert source.warning is None and source.error is None
    with FileSource(_cut(path), block_size=4096) as source:
        held = sum(b.samples.size for b in _drain(source)) / sr
        assert source.error is None and 2.0 < held < 6.0
        assert f"{held:.2f} s" in source.warning and "\n" not in source.warning
        if fmt != "ogg":  # an Ogg file announces no length; it lacks its end-of-stream page
            assert "truncated" in source.warning and "8.00 s" in source.warning


def test_read_error_mid_file_ends_the_audio_there(tmp_path: Path) -> None:
    sr = 22050
    path = tmp_path / "song.flac"
    sf.write(str(path), _tone(sr, 12.0, 2), sr)
    with FileSource(_cut(path), block_size=4096) as source:
        held = sum(b.samples.size for b in _drain(source)) / sr
        assert source.finished and 0.5 < held < 9.0
    assert f"stopped decoding at {held:.2f} s of 12.00 s" in source.error
    assert source.warning is None


def test_duration_stops_a_file(tmp_path: Path) -> None:
    sr = 8000
    path = tmp_path / "long.wav"
    sf.write(str(path), _tone(sr, 3.0, 1), sr)
    with FileSource(path, block_size=1000, duration=1.25) as source:
        blocks = _drain(source)
        assert source.warning is None
    assert sum(b.samples.size for b in blocks) == int(1.25 * sr)
