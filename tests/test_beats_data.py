"""The tracker on real beat-annotated music (shared data) and the command-line entry point."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf

from realtime.beats import evaluate

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("CHOREO_SHARED", REPO.parent / "shared"))
BEATS_DEV = SHARED / "data" / "beats-dev"
TANG = SHARED / "data" / "tang2018"
GTZAN = SHARED / "data" / "beats-gtzan"

@pytest.mark.skipif(not BEATS_DEV.is_dir(), reason=f"shared beat data not found at {BEATS_DEV}")
def test_beats_dev_f_measure_beats_raw_aubio() -> None:
    clips = evaluate.beats_dev_clips(SHARED)
    assert len(clips) >= 5
    result = evaluate.evaluate_set(clips, with_aubio=True)
    ours, aubio = result["mean"]["ours"], result["mean"]["aubio"]
    # measured 0.87 (raw aubio 0.49; 0.78 before the learned beat activation, 0.76 before the sound-led
    # tempo prior, 0.84 before the slower prior).
    # Two clips have beat and off-beat equally loud, so their phase is a coin flip that moves the mean by
    # ~0.05 with any change: the threshold allows that, not a regression
    assert ours["F"] >= 0.72
    assert ours["F"] > aubio["F"] + 0.2
    # measured 0.83 (0.86 before the sound-led prior: the harp clip now spends 16 s at twice its tempo and
    # the march changes to its right level mid-clip; 0.78 before the learned beat activation)
    assert ours["AMLt"] >= 0.72
    assert ours["wrong_level"] <= 2  # measured 1 of 10


@pytest.mark.skipif(not (TANG / "manifest.csv").exists(), reason=f"tang2018 data not found at {TANG}")
def test_tang2018_valid_songs() -> None:
    clips = evaluate.tang_clips(SHARED, "valid")
    assert len(clips) == 5
    result = evaluate.evaluate_set(clips, with_aubio=False)
    ours = result["mean"]["ours"]
    assert ours["F"] >= 0.88  # measured 0.94 (raw aubio 0.70)
    assert ours["wrong_level"] == 0
    # two waltzes: W_24 found in 3; W_10 flips between 3 and 4 with each refit of the bar model (its
    # downbeat F 0.32-0.33 either way), at 4 since the learned beat activation
    assert ours["bar_clips"] == 2 and ours["meter_right"] >= 1
    assert ours["downbeat_F"] >= 0.35  # measured 0.52 (0.55 before the learned beat activation)


@pytest.mark.skipif(not GTZAN.is_dir(), reason=f"beats-gtzan not found at {GTZAN}")
def test_beats_gtzan_genres() -> None:
    clips = evaluate.gtzan_clips(SHARED)
    assert len(clips) == 50
    result = evaluate.evaluate_set(clips, with_aubio=False)
    ours = result["mean"]["ours"]
    # measured 0.81 (0.79 before the learned beat activation, 0.74 before the sound-led tempo prior, 0.72
    # before the slower one)
    assert ours["F"] >= 0.75
    assert ours["wrong_level"] <= 14  # measured 12 of 50 (17 before, 23 before that)
    assert ours["downbeat_F"] >= 0.28  # measured 0.34


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "realtime.beats", *args], cwd=REPO, capture_output=True,
                          text=True, timeout=120)

@pytest.mark.skipif(not GTZAN.is_dir(), reason=f"shared GTZAN data not found at {GTZAN}")
def test_the_level_button_puts_clips_at_a_wrong_level_right() -> None:
    """The operator's x2 / half button pressed 8 s into the real recordings tracked at twice or half
    their tempo: measured on beats-gtzan, 9 clips, mean beat F from 10 s 0.616 -> 0.863, 8 better."""
    clips = evaluate.gtzan_clips(SHARED)
    results = {"beats-gtzan": evaluate.evaluate_set(clips, with_aubio=False)}
    rows = evaluate.level_button(results, {"beats-gtzan": clips}, evaluate.BeatTracker, 8.0)
    assert len(rows) >= 5
    assert np.mean([r["F_with"] for r in rows]) > np.mean([r["F_without"] for r in rows]) + 0.15
    assert sum(r["F_with"] > r["F_without"] for r in rows) >= 0.7 * len(rows)


def test_cli_prints_beats_of_a_click_file(tmp_path: Path) -> None:
    rate, bpm = 48000, 120.0
    signal = np.zeros(12 * rate, np.float32)
    click = (np.random.default_rng(0).standard_normal(900) * np.exp(-np.arange(900) / 250.0) * 0.5)
    for beat in np.arange(0.0, 12.0, 60.0 / bpm):
        at = int(beat * rate)
        signal[at:at + 900] += click[: signal[at:at + 900].size].astype(np.float32)
    path = tmp_path / "clicks.wav"
    sf.write(path, np.stack([signal, signal], axis=1), rate)  # stereo: the source mixes it down
    plain = run_cli(str(path))
    assert plain.returncode == 0, plain.stderr
    times = np.asarray([float(line) for line in plain.stdout.split()])
    late = times[times > 5.0]
    assert len(late) >= 12
    assert np.all(np.abs(late - np.round(late * 2.0) / 2.0) < 0.05)
    as_json = run_cli("--json", str(path))
    assert as_json.returncode == 0

    lines = [json.loads(line) for line in as_json.stdout.splitlines()]
    last = lines[-1]
    assert set(last) == {"time", "bpm", "confidence", "downbeat", "meter"}
    assert abs(last["bpm"] - bpm) < 1.2
    assert all(isinstance(line["downbeat"], bool) and line["meter"] in (3, 4) for line in lines)

def test_cli_rejects_bad_input_with_one_line(tmp_path: Path) -> None:
    missing = run_cli(str(tmp_path / "nope.wav"))
    garbage_path = tmp_path / "garbage.wav"
    garbage_path.write_bytes(b"not audio at all")
    garbage = run_cli(str(garbage_path))
    for result in (missing, garbage):
        assert result.returncode != 0
        assert result.stdout == ""
        lines = result.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error:")


def test_evaluate_without_data_says_so(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert evaluate.main(["--data", str(tmp_path), "--json", str(tmp_path / "out.json")]) == 2
    assert "no beat data" in capsys.readouterr().err


def test_evaluate_rejects_a_bad_bar_model_with_one_line(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    model = tmp_path / "bars.json"
    model.write_text(json.dumps({"weights": [0.5, 1.0], "bias": 0.0}))
    assert evaluate.main(["--data", str(tmp_path), "--bar-model", str(model)]) == 2
    assert capsys.readouterr().err.strip() == f"error: cannot read bar model {model}: bar model needs 129 weights, has 2"


def test_train_bars_learns_the_bar_of_an_accented_click_track(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """The training command on a two-clip set (the layout of beats-dev) fits a model that finds the bars of
    another; its cross-validation scores each clip unseen."""
    from test_beats_tracker import bar_track

    from realtime.beats import train_bars
    from realtime.beats.tracker import BeatTracker, load_bar_model

    rate = 22050
    folder = tmp_path / "data" / "beats-dev"
    folder.mkdir(parents=True)
    for bpm in (100.0, 84.0):
        signal, bar_starts = bar_track(4, bpm, 40.0, rate)
        sf.write(folder / f"clicks_{bpm:.0f}.flac", signal, rate)
        np.savetxt(folder / f"clicks_{bpm:.0f}.beats", np.arange(0.0, 40.0, 60.0 / bpm))
        np.savetxt(folder / f"clicks_{bpm:.0f}.downbeats", bar_starts)
    out = tmp_path / "bars.json"
    assert train_bars.main(["--data", str(tmp_path), "--out", str(out)]) == 0
    model = load_bar_model(out)
    assert model["trained_on"] == {"dev": 2, "gtzan": 0, "tang": 0} and model["runs"] > 80
    tracker = BeatTracker(rate, bar_model=model)
    test_signal, test_bars = bar_track(4, 120.0, 30.0, rate)  # another tempo than the training clips'
    states = tracker.process(test_signal, 0)
    downbeats = np.asarray([s.beat_sample / rate for s in states if s.downbeat and 15.0 < s.sample / rate < 29.9])
    assert len(downbeats) >= 6
    assert np.all(np.min(np.abs(downbeats[:, None] - test_bars[None, :]), axis=1) < 0.05)
    capsys.readouterr()
    assert train_bars.main(["--data", str(tmp_path), "--cross-validate", "2"]) == 0
    assert capsys.readouterr().out.startswith("beats-dev: downbeat F ")


def write_click_set(root: Path, rate: int) -> None:
    """Two 30 s click tracks (90 and 140 BPM, 4/4) with their beats, laid out as beats-dev is."""
    from test_beats_tracker import bar_track

    folder = root / "data" / "beats-dev"
    folder.mkdir(parents=True)
    for bpm in (90.0, 140.0):
        signal, _ = bar_track(4, bpm, 30.0, rate)
        sf.write(folder / f"clicks_{bpm:.0f}.flac", signal, rate)
        np.savetxt(folder / f"clicks_{bpm:.0f}.beats", np.arange(0.0, 30.0, 60.0 / bpm))


def test_train_tempo_fits_a_prior_that_keeps_the_annotated_level(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """The training command on a two-clip set (the layout of beats-dev) writes a model the tracker loads,
    which tracks a click track at its annotated tempo; a bad model is refused with one line."""
    from test_beats_tracker import bar_track

    from realtime.beats import train_tempo
    from realtime.beats.tracker import BeatTracker, load_tempo_model

    rate = 22050
    write_click_set(tmp_path, rate)
    out = tmp_path / "tempo.json"
    assert train_tempo.main(["--data", str(tmp_path), "--out", str(out)]) == 0
    model = load_tempo_model(out)
    assert model["trained_on"] == {"dev": 2, "gtzan": 0, "tang": 0} and model["rows"] > 40
    assert model["rows_at_the_right_level"]["dev"] > 0.9
    test_signal, _ = bar_track(4, 120.0, 30.0, rate)
    states = BeatTracker(rate, tempo_model=model).process(test_signal, 0)
    assert abs(np.median([s.bpm for s in states if s.sample > 15 * rate]) - 120.0) < 2.0
    capsys.readouterr()
    assert train_tempo.main(["--data", str(tmp_path), "--cross-validate", "2"]) == 0  # each clip scored unseen
    assert capsys.readouterr().out.startswith("beats-dev: F ")
    model["u"] = model["u"][:3]
    out.write_text(json.dumps(model))
    assert evaluate.main(["--tempo-model", str(out), "--json", str(tmp_path / "out.json")]) == 2
    assert capsys.readouterr().err.strip() == (f"error: cannot read tempo model {out}: "
                                               "tempo model needs 11 weights per term")


def test_train_onsets_fits_an_activation_that_marks_the_beats(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """The training command on a two-clip set (the layout of beats-dev) writes a model the tracker
    loads, whose activation is higher on the clicks than between them; a bad one is refused with one line."""
    from test_beats_tracker import bar_track

    from realtime.beats import train_onsets
    from realtime.beats.tracker import BeatTracker, OnsetEnvelope, default_hop, load_onset_model

    rate = 22050
    write_click_set(tmp_path, rate)
    out = tmp_path / "onsets.json"
    assert train_onsets.main(["--data", str(tmp_path), "--out", str(out), "--steps", "150"]) == 0
    model = load_onset_model(out)
    assert model["trained_on"]["beats-dev"] == 2 and model["command"] == "python -m realtime.beats.train_onsets"
    signal, _ = bar_track(4, 120.0, 20.0, rate)
    tracker = BeatTracker(rate, onset_model=model)
    hop = default_hop(rate)
    activation = []
    for first in range(0, signal.size // hop - OnsetEnvelope.BATCH, OnsetEnvelope.BATCH):
        tracker.onsets.process(signal[first * hop:(first + OnsetEnvelope.BATCH) * hop].reshape(-1, hop))
        activation.append(tracker.activation.process(tracker.onsets.features))
    activation = np.concatenate(activation)
    frames = np.rint(np.arange(1.0, 19.0, 0.5) * rate / hop).astype(int)
    on = np.max([activation[frames + shift] for shift in (-1, 0, 1)], axis=0)
    between = activation[frames + int(0.25 * rate / hop)]
    assert np.median(on) > np.median(between) + 0.3
    model["w1"] = model["w1"][:3]
    out.write_text(json.dumps(model))
    capsys.readouterr()
    assert evaluate.main(["--onset-model", str(out), "--json", str(tmp_path / "out.json")]) == 2
    assert capsys.readouterr().err.strip().startswith(f"error: cannot read onset model {out}: onset model needs")
    assert train_onsets.main(["--data", str(tmp_path), "--hold-out", "dev", "--out", str(out)]) == 2
    assert capsys.readouterr().err.strip() == "error: no clips left to train on without dev"
