"""The causal mel: streaming frames equal whole-file frames, causality, rate invariance."""

import numpy as np
import pytest

from realtime.mel import MelConfig, StreamingMel, mel_frames


def _stream(signal: np.ndarray, config: MelConfig, rng: np.random.Generator) -> np.ndarray:
    mel = StreamingMel(config)
    out, i = [], 0
    while i < signal.size:
        n = int(rng.integers(1, 4097))
        out.append(mel.process(signal[i:i + n]))
        i += n
    return np.concatenate(out)


@pytest.mark.parametrize("sample_rate", [44100, 48000, 22050])
@pytest.mark.parametrize("fps", [25, 30, 60])
def test_streaming_equals_whole_file(sample_rate: int, fps: int) -> None:
    rng = np.random.default_rng(sample_rate + fps)
    t = np.arange(int(sample_rate * 2.5)) / sample_rate
    signal = (0.3 * np.sin(2 * np.pi * 440 * t) + 0.1 * rng.standard_normal(t.size)).astype(np.float32)
    whole = mel_frames(signal, sample_rate, fps)
    assert whole.shape == (signal.size * fps // sample_rate, 80)
    streamed = _stream(signal, MelConfig(sample_rate, fps), rng)
    assert streamed.shape == whole.shape
    assert np.max(np.abs(streamed - whole)) <= 1e-5


def test_frame_uses_no_future_samples() -> None:
    sr, fps = 48000, 25
    rng = np.random.default_rng(0)
    signal = rng.standard_normal(sr).astype(np.float32)
    base = mel_frames(signal, sr, fps)
    config = MelConfig(sr, fps)
    k = 10
    changed = signal.copy()
    changed[config.boundary(k):] = 0.0  # everything after frame k's boundary
    after = mel_frames(changed, sr, fps)
    np.testing.assert_array_equal(after[:k + 1], base[:k + 1])
    assert not np.allclose(after[k + 1], base[k + 1])


def test_features_match_across_sample_rates() -> None:
    """A model trained on 22.05 kHz features must hear the same thing from a 48 kHz card."""
    from scipy.signal import resample_poly

    rng = np.random.default_rng(3)
    sr = 44100
    t = np.arange(sr * 3) / sr
    tones = sum(np.sin(2 * np.pi * f * t) for f in (220, 660, 1500, 4000)) * 0.1
    signal = (tones + 0.02 * rng.standard_normal(t.size)).astype(np.float32)
    ref = mel_frames(resample_poly(signal, 1, 2).astype(np.float32), 22050)
    for rate, up, down in ((44100, 1, 1), (48000, 160, 147)):
        other = mel_frames(resample_poly(signal, up, down).astype(np.float32), rate)
        n = min(len(ref), len(other))
        # Bands below ~6 kHz (the resampling filters' transition bands are above).
        assert np.median(np.abs(other[5:n, :70] - ref[5:n, :70])) < 0.05


def test_silence_and_reset() -> None:
    config = MelConfig(22050)
    mel = StreamingMel(config)
    silent = mel.process(np.zeros(22050, np.float32))
    assert np.all(np.isfinite(silent))
    np.testing.assert_allclose(silent, np.log(config.log_floor), rtol=1e-6)
    mel.reset()
    assert mel.frames_emitted == 0
    assert mel.process(np.zeros(881, np.float32)).shape == (0, 80)
    assert mel.process(np.zeros(1, np.float32)).shape == (1, 80)


def test_bad_config() -> None:
    with pytest.raises(ValueError, match="fps"):
        MelConfig(44100, fps=0)
    with pytest.raises(ValueError, match="sample rate"):
        MelConfig(100)
