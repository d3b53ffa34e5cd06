"""Online beat tracker on synthetic click tracks: tempo, timing, tempo change, silence, robustness."""

from __future__ import annotations

import numpy as np
import pytest

from realtime.beats.tracker import BAND_GROUPS, BeatState, BeatTracker, OnsetEnvelope, default_hop

LOCKED_AFTER_S = 5.0  # judge beats once the tracker had time to lock (the evaluation skips 5 s too)


def click_track(bpm: float | list[tuple[float, float]], seconds: float, sample_rate: int,
                seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Decaying noise-burst clicks (beat times in s), over a faint noise floor.

    ``bpm`` is one tempo, or a list of (from second, bpm) segments for tempo changes.
    """
    segments = [(0.0, bpm)] if np.isscalar(bpm) else bpm
    beats, t = [], 0.0
    while t < seconds:
        beats.append(t)
        tempo = [b for start, b in segments if start <= t][-1]
        t += 60.0 / tempo
    rng = np.random.default_rng(seed)
    signal = 0.001 * rng.standard_normal(int(seconds * sample_rate))
    length = int(0.03 * sample_rate)
    click = rng.standard_normal(length) * np.exp(-np.arange(length) / (0.006 * sample_rate)) * 0.4
    for beat in beats:
        at = int(round(beat * sample_rate))
        part = signal[at:at + length]
        part += click[:part.size]
    return signal.astype(np.float32), np.asarray(beats)


def run(tracker: BeatTracker, signal: np.ndarray, block: int = 1024, start: int = 0) -> list[BeatState]:
    states: list[BeatState] = []
    for offset in range(0, signal.size, block):
        states.extend(tracker.process(signal[offset:offset + block], start + offset))
    return states


def fired(states: list[BeatState], sample_rate: int, start: int = 0) -> np.ndarray:
    return np.asarray([(s.beat_sample - start) / sample_rate for s in states if s.beat])


def nearest_error(estimated: np.ndarray, reference: np.ndarray) -> np.ndarray:
    return np.asarray([np.min(np.abs(reference - t)) for t in estimated])


@pytest.mark.parametrize(("bpm", "sample_rate"), [(90, 44100), (120, 44100), (128, 48000), (150, 22050)])
def test_click_tempo_and_beats(bpm: float, sample_rate: int) -> None:
    signal, reference = click_track(bpm, 20.0, sample_rate)
    tracker = BeatTracker(sample_rate)
    states = run(tracker, signal)
    late = [s for s in states if s.sample > LOCKED_AFTER_S * sample_rate]
    tempi = np.asarray([s.bpm for s in late])
    assert np.all(np.abs(tempi / bpm - 1.0) < 0.01), (tempi.min(), tempi.max())
    beats = fired(states, sample_rate)
    beats = beats[(beats > LOCKED_AFTER_S) & (beats < 20.0 - 0.1)]
    expected = reference[(reference > LOCKED_AFTER_S + 0.05) & (reference < 20.0 - 0.1)]
    assert abs(len(beats) - len(expected)) <= 1
    assert np.all(nearest_error(beats, reference) < 0.05)
    assert min(s.confidence for s in late) > 0.3


@pytest.mark.parametrize("factor", [0.5, 2.0])
def test_a_level_set_by_hand_holds_half_or_twice_the_tempo(factor: float) -> None:
    """The operator's x2 / half button: from the tempo heard (120 BPM clicks) to 60 or 240 BPM within a
    few beats, held there (the comb alone would keep 120), on the clicks (at 240 every other beat falls
    midway between two); None hands the level back. Refused before a lock and out of range."""
    rate = 44100
    signal, clicks = click_track(120.0, 20.0, rate)
    tracker = BeatTracker(rate)
    assert not tracker.set_level(factor)  # nothing heard yet
    split = 6 * rate
    states = run(tracker, signal[:split])
    assert abs(states[-1].bpm - 120.0) < 1.2
    assert tracker.set_level(factor)
    states = run(tracker, signal[split:], start=split)
    late = [s for s in states if s.sample > 9 * rate]
    assert all(abs(s.bpm / (120.0 * factor) - 1.0) < 0.01 for s in late)
    beats = fired(late, rate)
    beats = beats[beats < 19.9]
    grid = clicks if factor < 1 else np.sort(np.concatenate([clicks, clicks + 0.25]))
    assert np.all(nearest_error(beats, grid) < 0.05)
    assert np.allclose(np.diff(beats), 60.0 / (120.0 * factor), atol=0.02)
    assert tracker.set_level(None) and tracker.tempo.preferred is None


def test_a_level_out_of_range_is_refused() -> None:
    rate = 44100
    signal, _ = click_track(180.0, 8.0, rate)
    tracker = BeatTracker(rate)
    run(tracker, signal)
    assert not tracker.set_level(2.0)  # 360 BPM: beyond MAX_BPM
    assert tracker.tempo.preferred is None and tracker.set_level(0.5)


def test_beats_are_causal_and_the_prediction_holds() -> None:
    sample_rate = 44100
    tracker = BeatTracker(sample_rate)
    signal, _ = click_track(120, 15.0, sample_rate)
    states = run(tracker, signal)
    predicted_next = None
    for state in states:
        if state.beat:
            # a beat is reported in the hop that contains it (at most one hop late), never ahead
            assert state.sample - tracker.hop <= state.beat_sample <= state.sample
            if predicted_next is not None and state.sample > LOCKED_AFTER_S * sample_rate:
                assert abs(state.beat_sample - predicted_next) < 0.05 * sample_rate
        assert 0.0 <= state.phase <= 1.0
        predicted_next = state.next_beat_sample


def test_follows_a_tempo_change() -> None:
    sample_rate = 44100
    signal, reference = click_track([(0.0, 120.0), (15.0, 135.0)], 35.0, sample_rate)
    states = run(BeatTracker(sample_rate), signal)
    settled = 15.0 + 8.0
    tempi = np.asarray([s.bpm for s in states if s.sample > settled * sample_rate])
    assert np.all(np.abs(tempi / 135.0 - 1.0) < 0.01)
    beats = fired(states, sample_rate)
    assert np.all(nearest_error(beats[beats > settled], reference) < 0.05)


def test_silence_stops_beats_and_zeroes_confidence() -> None:
    sample_rate = 44100
    signal, _ = click_track(120, 10.0, sample_rate)
    signal = np.concatenate([signal, np.zeros(6 * sample_rate, np.float32)])
    states = run(BeatTracker(sample_rate), signal)
    after = [s for s in states if s.sample > 11.5 * sample_rate]
    assert all(s.confidence == 0.0 for s in after)
    assert not any(s.beat for s in after)
    assert any(s.beat for s in states if s.sample < 10 * sample_rate)


def test_digital_silence_never_fires() -> None:
    states = run(BeatTracker(48000), np.zeros(10 * 48000, np.float32))
    assert not any(s.beat for s in states)
    assert all(s.confidence == 0.0 for s in states)


def test_nan_inf_and_clipping_are_survived() -> None:
    sample_rate = 22050
    signal, reference = click_track(128, 20.0, sample_rate)
    signal = np.clip(signal * 20.0, -1.0, 1.0)  # hard clipped
    signal[sample_rate * 7: sample_rate * 7 + 300] = np.nan
    signal[sample_rate * 9: sample_rate * 9 + 10] = np.inf
    states = run(BeatTracker(sample_rate), signal)
    assert all(np.isfinite([s.bpm, s.confidence, s.phase]).all() for s in states)
    late = [s for s in states if s.sample > 12 * sample_rate]
    assert np.all(np.abs(np.asarray([s.bpm for s in late]) / 128.0 - 1.0) < 0.01)
    beats = fired(states, sample_rate)
    assert np.all(nearest_error(beats[beats > 12.0], reference) < 0.05)


def test_block_size_and_clock_origin_do_not_matter() -> None:
    sample_rate = 44100
    signal, _ = click_track(128, 12.0, sample_rate)
    reference = fired(run(BeatTracker(sample_rate), signal, block=512), sample_rate)
    assert len(reference) > 10
    rng = np.random.default_rng(1)
    tracker = BeatTracker(sample_rate)
    states, offset, origin = [], 0, 10**9
    while offset < signal.size:
        size = int(rng.integers(1, 4097))
        states.extend(tracker.process(signal[offset:offset + size], origin + offset))
        offset += size
    assert np.array_equal(fired(states, sample_rate, start=origin), reference)
    tracker.reset()
    assert np.array_equal(fired(run(tracker, signal, block=333), sample_rate), reference)


def test_dropped_block_keeps_the_clock() -> None:
    sample_rate = 44100
    signal, reference = click_track(120, 16.0, sample_rate)
    tracker = BeatTracker(sample_rate)
    states = []
    for offset in range(0, signal.size, 1024):
        if offset // 1024 == 400:  # the source lost this block
            continue
        states.extend(tracker.process(signal[offset:offset + 1024], offset))
    beats = fired(states, sample_rate)
    assert np.all(nearest_error(beats[beats > LOCKED_AFTER_S], reference) < 0.05)


def test_rejects_a_bad_sample_rate() -> None:
    with pytest.raises(ValueError, match="sample rate"):
        BeatTracker(0)


@pytest.mark.parametrize("sample_rate", [22050, 44100, 48000])
def test_onset_flux_is_that_of_aubio_pvoc_frames(sample_rate: int) -> None:
    """The batched numpy spectrum reads what aubio's phase vocoder would, hop by hop."""
    import aubio

    hop = default_hop(sample_rate)
    signal, _ = click_track(120, 3.0, sample_rate)
    hops = signal[:signal.size // hop * hop].reshape(-1, hop)
    onsets = OnsetEnvelope(sample_rate, hop)
    batched = np.concatenate([onsets.process(hops[i:i + 50]) for i in range(0, len(hops), 50)])
    pvoc = aubio.pvoc(onsets.window, hop)
    bank = aubio.filterbank(24, onsets.window)
    bank.set_mel_coeffs(float(sample_rate), 40.0, min(16000.0, sample_rate / 2.0 - 100.0))
    previous = np.zeros(24, np.float32)
    expected = []
    for samples in hops:
        bands = np.log1p(100.0 * bank(pvoc(samples)))
        rise = np.maximum(bands - previous, 0.0)
        previous = bands
        expected.append([rise[first:last].sum() for first, last in BAND_GROUPS])
    np.testing.assert_allclose(batched, np.asarray(expected), rtol=1e-4, atol=1e-4)


def bar_track(meter: int, bpm: float, seconds: float, sample_rate: int) -> tuple[np.ndarray, np.ndarray]:
    """A bar-accented click track (bar start times in s): on the first beat of each bar a low kick and a new
    chord, on the other beats a quiet high tick; the chord holds for the bar."""
    rng = np.random.default_rng(3)
    t = np.arange(int(seconds * sample_rate)) / sample_rate
    signal = 0.001 * rng.standard_normal(t.size)
    period = 60.0 / bpm
    starts = np.arange(0.0, seconds - 0.1, meter * period)
    kick_t = np.arange(int(0.15 * sample_rate)) / sample_rate
    kick = 0.8 * np.sin(2 * np.pi * (50.0 * kick_t + 60.0 * (1 - np.exp(-kick_t / 0.03)) * 0.03)) * np.exp(-kick_t / 0.05)
    tick = 0.12 * rng.standard_normal(int(0.02 * sample_rate)) * np.exp(-np.arange(int(0.02 * sample_rate)) / (0.003 * sample_rate))
    roots = [220.0, 293.66, 329.63, 246.94]  # A, D, E, B: a new chord every bar
    for bar, start in enumerate(starts):
        for beat in range(meter):
            at = int(round((start + beat * period) * sample_rate))
            sound = kick if beat == 0 else tick
            part = signal[at:at + sound.size]
            part += sound[:part.size]
        span = slice(int(start * sample_rate), int(min(start + meter * period, seconds) * sample_rate))
        root = roots[bar % len(roots)]
        for ratio in (1.0, 1.26, 1.5):
            signal[span] += 0.05 * np.sin(2 * np.pi * root * ratio * t[span])
    return signal.astype(np.float32), starts


@pytest.mark.parametrize(("meter", "bpm", "sample_rate"), [(3, 90.0, 44100), (4, 120.0, 22050), (3, 150.0, 48000)])
def test_meter_and_downbeats_of_an_accented_click_track(meter: int, bpm: float, sample_rate: int) -> None:
    signal, bar_starts = bar_track(meter, bpm, 30.0, sample_rate)
    states = run(BeatTracker(sample_rate), signal)
    late = [s for s in states if s.sample > 15.0 * sample_rate]
    assert all(s.meter == meter for s in late)
    assert all((s.meter_contrast > 0) == (meter == 3) for s in late)  # the evidence the style recogniser reads
    assert all(1 <= s.bar_position <= s.meter for s in states)
    downbeats = np.asarray([s.beat_sample / sample_rate for s in late if s.downbeat])
    downbeats = downbeats[downbeats < 29.9]  # the grid runs on to the end of the sound
    expected = bar_starts[(bar_starts > 15.1) & (bar_starts < 29.9)]
    assert abs(len(downbeats) - len(expected)) <= 1
    assert np.all(nearest_error(downbeats, bar_starts) < 0.05)
    # the beats in between count up 2, 3 (, 4)
    positions = [s.bar_position for s in late if s.beat]
    assert all(b == a % meter + 1 for a, b in zip(positions, positions[1:]))


def test_a_missing_or_corrupt_beat_model_is_one_clear_error(tmp_path):
    """The tempo prior's, the beat activation's and the bar model's weights: a bad file names itself and
    its rebuild command."""
    from realtime.beats.tracker import BeatModelError, load_bar_model, load_onset_model, load_tempo_model

    bad = tmp_path / "tempo_model.json"
    bad.write_text("{not json")
    with pytest.raises(BeatModelError, match="tempo_model.json.*train_tempo"):
        load_tempo_model(bad)
    for wrong in ("[1, 2]", "{}"):
        bad.write_text(wrong)
        with pytest.raises(BeatModelError, match="not a weights object"):
            load_tempo_model(bad)
    with pytest.raises(BeatModelError, match="absent.json.*train_bars"):
        load_bar_model(tmp_path / "absent.json")
    bad.write_text('{"context": 8}')
    with pytest.raises(BeatModelError, match="tempo_model.json is not a weights object.*train_onsets"):
        load_onset_model(bad)
    assert load_tempo_model() and load_bar_model() and load_onset_model()  # the shipped ones load


def test_the_onset_activation_is_its_training_network_on_any_blocks() -> None:
    """The numpy activation the tracker runs equals the torch network it was trained as (the weight
    layout, the causal padding, the standardisation), whatever the blocks' sizes."""
    torch = pytest.importorskip("torch")
    from realtime.beats import train_onsets
    from realtime.beats.tracker import OnsetActivation

    torch.manual_seed(0)
    net = train_onsets.network()
    features = np.random.default_rng(0).standard_normal((150, 40))
    inputs = train_onsets.activation_inputs(features)
    model = train_onsets.weights(net, inputs.mean(axis=0), inputs.std(axis=0))
    standard = (inputs - np.asarray(model["mean"])) / np.asarray(model["scale"])
    with torch.no_grad():
        expected = torch.sigmoid(net(torch.from_numpy(standard.T[None].astype(np.float32))))[0, 0].numpy()
    activation = OnsetActivation(model)
    got = np.concatenate([activation.process(features[a:b]) for a, b in ((0, 1), (1, 64), (64, 100), (100, 150))])
    np.testing.assert_allclose(got, expected, atol=1e-4)
    activation.reset()
    np.testing.assert_allclose(activation.process(features[:64]), expected[:64], atol=1e-4)
