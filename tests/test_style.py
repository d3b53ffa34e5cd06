"""The style recogniser: glide, model checks, the CLI, the engine's auto mode, and real songs."""
from __future__ import annotations

import csv
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import REPO, shared_path
from realtime.audio import FileSource
from realtime.beats.tracker import BeatState
from realtime.dance import DEFAULT_MODEL, DanceRuntime
from realtime.engine import Engine
from realtime.groove import demo_groove_wav
from realtime.mel import MelConfig
from realtime.osc.schema import STYLES
from realtime.style import DEFAULT_STYLE_MODEL, StyleGlide, StyleModel, StyleModelError, StyleRecogniser
from realtime.style.features import StyleFeatures
from realtime.style.stream import analysed_frames

FPS = 25


@pytest.fixture(scope="module")
def groove_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("style") / "groove.wav"
    path.write_bytes(demo_groove_wav(44100, 20.0, 3).read())
    return path


def test_glide_starts_even_ignores_a_flicker_and_never_jumps() -> None:
    glide = StyleGlide(4, FPS, confident=0.55, switch_margin=0.2, hold_s=2.0, glide_s=2.0, smooth_s=1.0)
    tango, waltz = np.array([0.05, 0.05, 0.85, 0.05]), np.array([0.05, 0.05, 0.05, 0.85])
    unsure = np.array([0.3, 0.3, 0.2, 0.2])
    # 4 s unsure, 10 s tango, 1 s waltz (a flicker), 5 s tango, 10 s waltz
    plan = [unsure] * 100 + [tango] * 250 + [waltz] * 25 + [tango] * 125 + [waltz] * 250
    history = np.array([glide.process(p).copy() for p in plan])
    steps = np.abs(np.diff(history, axis=0)).max(axis=1)
    assert steps.max() <= 1.0 / (2.0 * FPS) + 1e-12  # a full switch takes at least 2 s
    assert np.allclose(history.sum(axis=1), 1.0)
    assert np.allclose(history[:100], 0.25)  # not confident: the even blend
    assert history[375 + 120].argmax() == 2 and history[375 + 120, 2] == 1.0  # the flicker did not switch
    assert history[-1, 3] == 1.0
    switch = 500 + int(np.argmax(history[500:, 3] > 0.5))
    assert 500 + 2 * FPS < switch < 500 + 5 * FPS  # held for 2 s, then the glide: a few seconds


def test_glide_times_are_seconds_however_often_probabilities_come() -> None:
    """Probabilities every 5 frames (the recogniser's decisions) smooth, hold and switch on the
    same clock as probabilities every frame."""
    tango, waltz = np.array([0.05, 0.05, 0.85, 0.05]), np.array([0.05, 0.05, 0.05, 0.85])
    plan = [tango] * 250 + [waltz] * 250
    switches = []
    for every in (1, 5):
        glide = StyleGlide(4, FPS, every=every)
        history = np.array([glide.process(p if k % every == 0 else None).copy() for k, p in enumerate(plan)])
        chosen = int(np.argmax(history[:, 2] > 0.5))
        switches.append((chosen, 250 + int(np.argmax(history[250:, 3] > 0.5))))
    (chosen_1, switch_1), (chosen_5, switch_5) = switches
    assert abs(chosen_1 - chosen_5) <= 5 and abs(switch_1 - switch_5) <= 5, switches
    assert switch_1 - 250 < 6 * FPS  # smoothed 3 s, held 1.5 s, then the glide's 1 s to half


def test_glide_without_new_probabilities_holds() -> None:
    glide = StyleGlide(4, FPS)
    for _ in range(200):
        glide.process(np.array([0.9, 0.04, 0.03, 0.03]))
    assert glide.process(None)[0] == 1.0
    glide.reset()
    assert np.allclose(glide.process(None), 0.25)


def test_glide_commits_to_the_likeliest_within_decide_s() -> None:
    glide = StyleGlide(4, FPS, confident=0.55, decide_s=6.0)
    unsure = np.array([0.2, 0.35, 0.25, 0.2])  # never confident
    history = [glide.process(unsure).copy() for _ in range(10 * FPS)]
    assert np.allclose(history[6 * FPS - 1], 0.25)  # the even blend until then
    assert glide.choice == 1 and history[-1][1] == 1.0


def test_rhythm_autocorrelation_is_the_running_mean_of_lagged_products() -> None:
    """The in-place update equals the plain definition: acf[lag] = running mean over frames t of
    c_t c_(t - lag), the centred flux, with weight 1/n for the first memory_s then fixed."""
    config = MelConfig(22050, FPS)
    features = StyleFeatures(config, memory_s=2.0)
    rng = np.random.default_rng(4)
    mels = rng.normal(-2.0, 1.5, (400, config.n_mels)).astype(np.float32)
    for mel in mels:
        features.process(mel, None)
    flux = np.concatenate([[0.0], np.maximum(np.diff(mels.astype(np.float64), axis=0), 0.0).mean(axis=1)])
    alphas = np.maximum(1.0 / np.arange(1, len(mels) + 1), 1.0 / (2.0 * FPS))
    mean, centred = 0.0, []
    for value, alpha in zip(flux, alphas):
        mean += alpha * (value - mean)
        centred.append(value - mean)
    centred = np.asarray(centred)
    expected = np.zeros(features._lags)
    for t, alpha in enumerate(alphas):
        past = np.zeros(features._lags)
        past[:t + 1] = centred[t::-1][:features._lags]
        expected += alpha * (centred[t] * past - expected)
    features.vector(0.0)
    np.testing.assert_allclose(features._acf, expected, rtol=1e-4, atol=1e-9)


def test_timbre_is_the_spectral_shape_whatever_the_loudness() -> None:
    """The timbre features: the running mean of 8 band groups' mean log energy less the frame's
    mean, so the same spectrum at another level reads the same, and a brighter one differs."""
    config = MelConfig(22050, FPS)
    shape = np.linspace(2.0, -2.0, config.n_mels)  # darker towards the top, as music is
    rng = np.random.default_rng(5)

    def timbre(level: float, tilt: float) -> np.ndarray:
        features = StyleFeatures(config)
        for _ in range(5 * FPS):
            frame = level + tilt * shape + rng.normal(0.0, 0.3, config.n_mels)
            vector = features.process(frame.astype(np.float32), None)
        return vector[[features.names.index(f"timbre_{g}") for g in range(8)]]

    groups = (shape.reshape(8, -1).mean(axis=1) - shape.mean())
    quiet, loud, bright = timbre(-4.0, 1.0), timbre(0.6, 1.0), timbre(-4.0, 0.5)
    np.testing.assert_allclose(quiet, groups, atol=0.05)
    np.testing.assert_allclose(loud, quiet, atol=0.05)
    assert np.abs(bright - quiet).max() > 0.5


def meter_cues(beats_per_bar: int, level: float = 0.0) -> tuple[float, float]:
    """The two meter features after 40 s of a synthetic bar: a bass hit on each bar's first beat
    and a chord whose colour follows the beat's place in the bar, on a 100 BPM beat grid that
    real `BeatState`s (as the tracker gives them) report."""
    config = MelConfig(22050, FPS)
    features = StyleFeatures(config)
    rng = np.random.default_rng(beats_per_bar)
    period = 60.0 / 100.0 * config.sample_rate  # samples
    colours = rng.normal(0.0, 1.0, (beats_per_bar, config.n_mels))
    vector = None
    for k in range(40 * FPS):
        sample = config.boundary(k)
        beat, phase = divmod(sample / period, 1.0)
        place = int(beat) % beats_per_bar
        frame = level + 0.8 * colours[place] + rng.normal(0.0, 0.2, config.n_mels)
        if place == 0 and phase < 0.15:
            frame[:12] += 3.0  # the bass on beat 1
        state = BeatState(sample, False, None, 100.0, 1.0, round((beat + 1) * period), phase)
        vector = features.process(frame.astype(np.float32), state) if k < 40 * FPS - 1 else features.vector(100.0)
    return tuple(float(vector[features.names.index(name)]) for name in ("meter_spectral", "meter_bass"))


def test_meter_cues_tell_a_bar_of_3_from_a_bar_of_4_whatever_the_loudness() -> None:
    waltz, four, loud_waltz = meter_cues(3), meter_cues(4), meter_cues(3, level=3.0)
    assert waltz[0] > 0.2 and waltz[1] > 0.2, waltz
    assert four[0] < -0.2 and four[1] < -0.2, four
    np.testing.assert_allclose(loud_waltz, waltz, atol=0.05)


def shipped_copy(tmp_path: Path) -> Path:
    path = tmp_path / "style.npz"
    shutil.copy(DEFAULT_STYLE_MODEL, path)
    shutil.copy(DEFAULT_STYLE_MODEL.with_suffix(".json"), path.with_suffix(".json"))
    return path


def test_model_is_checked_on_load(tmp_path: Path) -> None:
    config = MelConfig(22050, FPS)
    path = shipped_copy(tmp_path)
    assert StyleModel.load(path, config, StyleFeatures(config)).styles == STYLES
    with pytest.raises(StyleModelError, match="other mel parameters"):
        StyleModel.load(path, MelConfig(22050, 30), StyleFeatures(MelConfig(22050, 30)))
    with pytest.raises(StyleModelError, match="other feature parameters"):
        StyleModel.load(path, config, StyleFeatures(config, memory_s=5.0))
    meta = json.loads(path.with_suffix(".json").read_text())
    path.with_suffix(".json").write_text(json.dumps({**meta, "format": "something-else"}))
    with pytest.raises(StyleModelError, match="is not a choreo-style-v1"):
        StyleModel.load(path, config, StyleFeatures(config))
    path.with_suffix(".json").write_text(json.dumps(meta))
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(StyleModelError, match="sha256 does not match"):
        StyleModel.load(path, config, StyleFeatures(config))
    with pytest.raises(StyleModelError, match="not found"):
        StyleModel.load(tmp_path / "absent.npz", config, StyleFeatures(config))


def test_model_scores_by_the_stage_of_the_song_heard() -> None:
    """The early stage until `until_s[0]` seconds heard, then the late one; one vector or many."""
    features = np.ones((2, 3))
    weights = np.zeros((2, 3, 4))
    bias = np.array([[2.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 2.0]])
    model = StyleModel(STYLES, np.array([20.0, np.inf]), np.zeros((2, 3)), np.ones((2, 3)), weights, bias)
    early, late = model.predict(features[0], 19.9), model.predict(features[0], 20.0)
    assert early.argmax() == 0 and late.argmax() == 3 and np.isclose(early.sum(), 1.0)
    np.testing.assert_allclose(model.predict(features, np.array([5.0, 300.0])), [early, late])


def test_cli_prints_once_a_second(groove_file: Path) -> None:
    result = subprocess.run([sys.executable, "-m", "realtime.style", str(groove_file)], cwd=REPO,
                            capture_output=True, text=True, check=True)
    lines = result.stdout.splitlines()
    assert lines[0] == "time_s dominant w_cha-cha w_rumba w_tango w_waltz"
    rows = [line.split() for line in lines[1:]]
    assert [int(r[0]) for r in rows] == list(range(1, 21))
    weights = np.array([[float(v) for v in r[2:]] for r in rows])
    assert np.allclose(weights.sum(axis=1), 1.0, atol=2e-3)
    assert rows[0][1] == "blend" and np.allclose(weights[0], 0.25)  # nothing decided in the first second
    for row, w in zip(rows, weights):
        assert row[1] == ("blend" if w.max() < 0.5 else STYLES[int(w.argmax())])
    bad = subprocess.run([sys.executable, "-m", "realtime.style", str(groove_file.with_name("none.wav"))],
                         cwd=REPO, capture_output=True, text=True)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "not found" in bad.stderr


class Keep:
    """An engine sink that keeps every frame."""

    def __init__(self) -> None:
        self.frames: list = []

    def process(self, frame) -> None:
        self.frames.append(frame)


def test_engine_in_auto_mode_dances_the_recognisers_weights(groove_file: Path) -> None:
    """One way: the show's engine and the offline path pick the same weights, frame by frame."""
    with FileSource(groove_file, block_size=FileSource.FAST_BLOCK) as source:
        recogniser = StyleRecogniser(MelConfig(source.sample_rate, FPS), STYLES)
        offline = np.array([recogniser.process(mel, state) for mel, state in analysed_frames(source, FPS)])
    runtime = DanceRuntime(DEFAULT_MODEL)
    keep = Keep()
    with FileSource(groove_file, block_size=1024) as source:  # small blocks, as live
        engine = Engine(source, runtime, fps=FPS, sinks=[keep])
        engine.run()
    frames = keep.frames
    live = np.array([f.style_weights for f in frames])
    order = [runtime.styles.index(s) for s in STYLES]
    assert engine.state.auto and len(live) == len(offline)
    np.testing.assert_allclose(live[:, order], offline, atol=1e-6)
    assert {f.style for f in frames[-25:]} == {runtime.styles[int(live[-1].argmax())]}
    timeline = list(engine.stats.style_timeline)
    assert timeline[0]["style"] == "blend" and timeline[0]["source"] == "auto"


def test_given_style_overrides_and_none_means_auto(groove_file: Path) -> None:
    runtime = DanceRuntime(DEFAULT_MODEL)
    with FileSource(groove_file) as source:
        assert Engine(source, runtime, style=None).state.auto
        given = Engine(source, runtime, style="tango")
    assert not given.state.auto and given.style_blend["tango"] == 1.0


def test_valid_songs_decided_within_10_s() -> None:
    """The held-out valid songs, streamed as live: each decided (a style, not the blend) within
    10 s of music. Right 15 s in: 4 of the 5 (the goal is 5; docs/style.md: R_9 is heard as a
    waltz until 66 s); 30 s in: 4 of the 5."""
    root = shared_path("data", "tang2018")
    with open(root / "manifest.csv", newline="") as handle:
        rows = [row for row in csv.DictReader(handle) if row["split"] == "valid"]
    at_15, at_30 = [], []
    for row in rows:
        with FileSource(root / "audio" / f"{row['id']}.ogg", block_size=FileSource.FAST_BLOCK) as source:
            recogniser = StyleRecogniser(MelConfig(source.sample_rate, FPS), STYLES)
            for k, (mel, state) in enumerate(analysed_frames(source, FPS, 30.0), start=1):
                weights = recogniser.process(mel, state)
                if k == 10 * FPS:
                    assert weights.max() >= 0.5, row["id"]
                if k == 15 * FPS:
                    at_15.append(recogniser.style == row["style"])
        at_30.append(recogniser.style == row["style"])
    assert len(rows) == 5 and sum(at_15) >= 4 and sum(at_30) >= 4, (at_15, at_30)


def test_new_song_cue_follows_a_dj_change_sooner(tmp_path: Path) -> None:
    """Two valid songs back to back with a 1 s crossfade and no pause (a DJ set): the running
    summary still holds the first song for a while, so the second's style wins only ~20 s in;
    with `new_song()` at the change (OSC `/choreo/song`) it is right within 15 s, over 5 s sooner
    (`python -m models.style_mixes` measures every pair)."""
    from models.style_mixes import pair

    root = shared_path("data", "tang2018")
    for first, second, style in (("C_6", "W_24", "waltz"), ("T_2", "C_6", "cha-cha")):
        result = pair(root, first, second, style, tmp_path)
        assert result["with_cue_s"] <= 15.0 and result["with_cue_s"] < result["without_cue_s"] - 5.0, result
