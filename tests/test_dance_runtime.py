"""The dance runtime on the shipped model: streaming steps, anchors, styles, clear load errors,
and `models.generate` through the live path (FileSource -> StreamingMel -> BeatTracker)."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf
from conftest import REPO

from realtime.audio import FileSource
from realtime.dance import DEFAULT_MODEL, BeatClock, BeatPhase, DanceModelError, DanceRuntime, parse_style
from realtime.pose import link_vectors
from realtime.skeleton import JOINT_NAMES


@pytest.fixture()
def model_copy(tmp_path):
    if not DEFAULT_MODEL.is_file():
        pytest.fail(f"the shipped model {DEFAULT_MODEL} is missing")
    target = tmp_path / "m.onnx"
    shutil.copy(DEFAULT_MODEL, target)
    shutil.copy(DEFAULT_MODEL.with_suffix(".json"), target.with_suffix(".json"))
    return target


def dance(runtime, frames, style, rng_seed=0, fire_every=12, first_beat=0):
    mel = np.random.default_rng(rng_seed).normal(-3, 2, (frames, 80)).astype(np.float32)
    out = []
    for k in range(frames):
        since = (k - first_beat) % fire_every
        beat = BeatPhase(k >= first_beat and since == 0, since / fire_every, fire_every / 25)
        out.append(runtime.step(mel[k], beat, style(k) if callable(style) else style))
    return np.stack(out)


def test_steps_give_finite_poses_on_the_fixed_skeleton():
    runtime = DanceRuntime()
    poses = dance(runtime, 150, "waltz")
    assert poses.shape == (150, 21, 3) and poses.dtype == np.float32 and np.isfinite(poses).all()
    lengths = np.linalg.norm(link_vectors(poses, runtime.skeleton), axis=-1)
    assert np.abs(lengths - np.asarray(runtime.skeleton.lengths)).max() < 1e-4
    assert np.linalg.norm(np.diff(poses, axis=0), axis=-1).mean() > 1e-3  # it moves
    runtime.reset()
    assert np.array_equal(dance(runtime, 150, "waltz"), poses)  # reset = a fresh, identical dance


def test_styles_blend_and_switch_while_dancing():
    runtime = DanceRuntime()
    waltz = dance(runtime, 100, "waltz")
    runtime.reset()
    switched = dance(runtime, 100, lambda k: "waltz" if k < 50 else "cha-cha=0.5,tango=0.5")
    assert np.array_equal(switched[:50], waltz[:50]) and not np.allclose(switched[50:], waltz[50:])
    weights = parse_style("cha-cha=1,waltz=3", runtime.styles)
    assert weights.sum() == pytest.approx(1.0) and weights[runtime.styles.index("waltz")] == 0.75
    with pytest.raises(ValueError, match="unknown style"):
        parse_style("polka", runtime.styles)
    huge = parse_style("tango=1e308,waltz=1e308", runtime.styles)  # no overflow to 0 / 0
    assert huge[runtime.styles.index("tango")] == huge[runtime.styles.index("waltz")] == 0.5


def test_a_live_style_switch_glides_without_a_jump():
    """The network's dance: the switch's frames move no more than either style's own dancing (the
    style input fades). The matched dance's switch: tests/test_motion_matching.py."""
    runtime = DanceRuntime(motion="generated")
    poses = dance(runtime, 200, lambda k: "waltz" if k < 100 else "cha-cha")
    body = poses - poses[:, :1]
    jump = np.linalg.norm(np.diff(body, axis=0), axis=-1).max(1)
    steady = max(jump[50:99].max(), jump[125:].max())
    assert jump[99:125].max() <= 1.25 * steady
    weights = [runtime._style.copy()]
    runtime.step(np.zeros(80, np.float32), BeatPhase(False, 0.5, 0.5), "waltz")
    weights.append(runtime._style.copy())
    assert 0 < weights[1][runtime.styles.index("waltz")] < 0.5  # on its way, not there at once


def test_anchors_change_the_dance_only_after_a_beat():
    runs = {mode: dance(DanceRuntime(anchor_mode=mode, motion="generated"), 60, "tango", fire_every=24, first_beat=10)
            for mode in ("bank", "generated", "off")}
    for mode in ("bank", "generated"):
        assert np.array_equal(runs[mode][:10], runs["off"][:10])  # no anchor before the first beat
        assert not np.allclose(runs[mode][10:], runs["off"][10:], atol=1e-4)
    assert not np.allclose(runs["bank"][10:], runs["generated"][10:], atol=1e-4)


def test_bank_anchors_are_real_key_poses_of_the_chosen_style():
    runtime = DanceRuntime(motion="generated")
    dance(runtime, 30, "rumba", fire_every=12, first_beat=5)
    anchor, valid = runtime.anchor_in_force
    assert valid == 1.0
    bank = np.asarray(runtime.meta["anchor_bank"]["rumba"], np.float32)
    assert np.abs(bank - anchor).sum(1).min() == 0.0


def test_metadata_mismatches_are_one_line_errors(model_copy):
    with pytest.raises(DanceModelError, match="fps") as error:
        DanceRuntime(model_copy, fps=30)
    assert "\n" not in str(error.value)
    meta_path = model_copy.with_suffix(".json")
    meta = json.loads(meta_path.read_text())
    meta["mel"]["n_mels"] = 64
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(DanceModelError, match="n_mels"):
        DanceRuntime(model_copy)
    meta["mel"]["n_mels"] = 80
    meta_path.write_text(json.dumps(meta))
    names = list(meta["skeleton"]["joint_names"])
    with pytest.raises(DanceModelError, match="skeleton"):
        DanceRuntime(model_copy, joint_names=names[::-1])
    DanceRuntime(model_copy, joint_names=list(JOINT_NAMES))  # the order the OSC feed and renderer use


def test_corrupt_or_missing_files_are_clear_errors(model_copy):
    meta_path = model_copy.with_suffix(".json")
    data = bytearray(model_copy.read_bytes())
    data[len(data) // 2:len(data) // 2 + 64] = b"\xff" * 64
    model_copy.write_bytes(bytes(data))
    with pytest.raises(DanceModelError, match="sha256"):
        DanceRuntime(model_copy)
    model_copy.write_bytes(b"not an onnx model at all")
    import hashlib
    meta = json.loads(meta_path.read_text())
    meta["onnx_sha256"] = hashlib.sha256(model_copy.read_bytes()).hexdigest()
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(DanceModelError, match="cannot load") as error:
        DanceRuntime(model_copy)
    assert "\n" not in str(error.value)
    meta_path.write_text("{ truncated")
    with pytest.raises(DanceModelError, match="corrupt dance model metadata"):
        DanceRuntime(model_copy)
    with pytest.raises(DanceModelError, match="not found"):
        DanceRuntime(model_copy.with_name("absent.onnx"))


@dataclass
class State:
    sample: int
    beat: bool
    bpm: float
    next_beat_sample: int


def test_beat_clock_fires_on_the_frame_that_holds_the_beat():
    clock = BeatClock(22050)
    hop = 256
    states = [State(s, s == 256 * 40, 120.0, 256 * 40 + 11025 if s >= 256 * 40 else 256 * 40)
              for s in range(256, 256 * 60, hop)]
    clock.process(states)
    frames = [clock.frame((k + 1) * 22050 // 25) for k in range(17)]
    fired = [k for k, f in enumerate(frames) if f.fired]
    assert fired == [(256 * 40) * 25 // 22050]  # the frame whose boundary first passes the beat
    assert frames[-1].period_s == pytest.approx(0.5)
    assert 0.0 <= frames[fired[0]].phase < 0.1


def click_track(path: Path, seconds: float = 8.0, bpm: float = 120.0, rate: int = 22050) -> int:
    t = np.arange(int(seconds * rate)) / rate
    signal = 0.05 * np.sin(2 * np.pi * 220 * t)
    for beat in np.arange(0.25, seconds, 60 / bpm):
        i = int(beat * rate)
        signal[i:i + 400] += 0.8 * np.exp(-np.arange(len(signal[i:i + 400])) / 60.0)
    sf.write(str(path), signal.astype(np.float32), rate)
    return len(signal)


def run_generate(*args):
    return subprocess.run([sys.executable, "-m", "models.generate", *map(str, args)], cwd=REPO,
                          capture_output=True, text=True, timeout=120)


def test_generate_streams_a_file_deterministically(tmp_path):
    audio = tmp_path / "clicks.wav"
    n = click_track(audio)
    outs = []
    for seed, name in ((3, "a"), (3, "b"), (6, "c")):  # (seeds 4 and 5 dance these 8 s as 3 does)
        result = run_generate(audio, "--out", tmp_path / f"{name}.npy", "--seed", seed,
                              "--style", "cha-cha=0.5,waltz=0.5")
        assert result.returncode == 0, result.stderr
        outs.append(np.load(tmp_path / f"{name}.npy"))
    assert outs[0].shape == (n * 25 // 22050, 21, 3) and outs[0].dtype == np.float32
    assert np.array_equal(outs[0], outs[1]) and not np.array_equal(outs[0], outs[2])
    assert "beats fired" in result.stdout and " 0 beats" not in result.stdout


def test_generate_bad_input_is_one_line_error(tmp_path):
    result = run_generate(tmp_path / "absent.wav", "--out", tmp_path / "x.npy")
    assert result.returncode == 2 and result.stderr.strip().count("\n") == 0
    assert result.stderr.startswith("error:")
    audio = tmp_path / "clicks.wav"
    click_track(audio, seconds=2.0)
    result = run_generate(audio, "--out", tmp_path / "x.npy", "--style", "polka")
    assert result.returncode == 2 and "unknown style" in result.stderr
    result = run_generate(audio, "--out", tmp_path / "x.npy", "--fps", "30")
    assert result.returncode == 2 and "fps" in result.stderr


def test_mdn_noise_is_smooth_over_frames_and_iid_on_request():
    """The LSTM-MDN's sampling noise is AR(1) across frames (its metadata), independent with smooth=False."""
    path = REPO / "models" / "lstm_mdn.onnx"
    lag1 = {}
    for smooth in (True, False):
        runtime = DanceRuntime(path, smooth=smooth, motion="generated")
        noise, gumbel = [], []
        for k in range(300):
            runtime.step(np.zeros(80, np.float32), BeatPhase(k % 12 == 0, (k % 12) / 12, 0.48), "rumba")
            noise.append(runtime.planner._noise[0].copy())
            gumbel.append(runtime.planner._gumbel[0].copy())
        n = np.asarray(noise)
        lag1[smooth] = float(np.mean([np.corrcoef(n[:-1, i], n[1:, i])[0, 1] for i in range(n.shape[1])]))
        held = np.mean([np.array_equal(a, b) for a, b in zip(gumbel[:-1], gumbel[1:])])
        assert (held > 0.8) if smooth else (held == 0.0)
        if not smooth:
            assert 0.9 < float(n.std()) < 1.1  # standard normal draws
    assert lag1[True] > 0.9 and abs(lag1[False]) < 0.15


def test_stall_guard_restarts_a_stalled_recurrent_state(tmp_path):
    """The guard's threshold from the metadata: never met -> a kick every 2 windows, state zeroed."""
    source = REPO / "models" / "lstm_mdn.onnx"
    target = tmp_path / "m.onnx"
    shutil.copy(source, target)
    meta = json.loads(source.with_suffix(".json").read_text())
    assert meta["stall_guard"]["min_speed"] > 0
    for min_speed, expected in ((1e6, 5), (0.0, 0)):
        meta["stall_guard"] = {"frames": 10, "min_speed": min_speed}
        target.with_suffix(".json").write_text(json.dumps(meta))
        runtime = DanceRuntime(target, motion="generated")
        kicks_at = []
        for k in range(101):
            runtime.step(np.zeros(80, np.float32), BeatPhase(k % 12 == 0, (k % 12) / 12, 0.48), "tango")
            if runtime.kicks > len(kicks_at):
                kicks_at.append(k)
                assert all(not s.any() for s in runtime.planner._states)
        assert len(kicks_at) == expected and runtime.kicks == expected
        assert np.all(np.diff(kicks_at) == 20)
    meta["stall_guard"] = {"frames": 10, "min_speed": 1e6}
    target.with_suffix(".json").write_text(json.dumps(meta))
    unguarded = DanceRuntime(target, stall_guard=False, motion="generated")
    for k in range(50):
        unguarded.step(np.zeros(80, np.float32), BeatPhase(False, 0.5, 0.48), "tango")
    assert unguarded.kicks == 0


def test_bad_sampling_or_guard_settings_are_one_line_errors(tmp_path):
    source = REPO / "models" / "lstm_mdn.onnx"
    target = tmp_path / "m.onnx"
    shutil.copy(source, target)
    good = json.loads(source.with_suffix(".json").read_text())
    for key, bad in (("sampling", {"noise_correlation": "lots"}), ("stall_guard", {"frames": 10}),
                     ("output_smoothing", {"min_cutoff_hz": -4.0}), ("output_smoothing", {"hz": 4}),
                     ("beat_accent", {"depth": 2.0}), ("beat_accent", {"amount": 0.1}),
                     ("foot_pin", {"max_stretch": -0.1}), ("foot_pin", {"stretch": 0.1})):
        meta = dict(good, **{key: bad})
        target.with_suffix(".json").write_text(json.dumps(meta))
        with pytest.raises(DanceModelError, match=key):
            DanceRuntime(target, motion="generated")


def test_output_smoothing_cuts_jitter_keeps_bones_and_feeds_back_the_raw_pose():
    """The shipped LSTM-MDN's metadata smoothing: same dance, far smaller joint accelerations,
    exact bone lengths, and the model's own (unsmoothed) features, so its dynamics are unchanged."""
    meta = json.loads(DEFAULT_MODEL.with_suffix(".json").read_text())
    assert meta["output_smoothing"]["min_cutoff_hz"] > 0
    runs = {}
    for smoothing in (True, False):
        runtime = DanceRuntime(DEFAULT_MODEL, output_smoothing=smoothing, beat_accent=False,
                               motion="generated")
        poses = dance(runtime, 300, "rumba")
        runs[smoothing] = (poses, runtime.features.copy())
    (smooth, smooth_features), (raw, raw_features) = runs[True], runs[False]
    np.testing.assert_array_equal(smooth_features, raw_features)  # the model danced the same
    acceleration = lambda p: float(np.linalg.norm(np.diff(p, 2, axis=0), axis=-1).mean())
    assert acceleration(smooth) < 0.6 * acceleration(raw)
    assert 0.005 < float(np.abs(smooth - raw).mean()) < 0.1  # near the raw dance (metres), not it
    skeleton = DanceRuntime(DEFAULT_MODEL).skeleton
    lengths = np.linalg.norm(link_vectors(smooth, skeleton), axis=-1)
    np.testing.assert_allclose(lengths, np.broadcast_to(skeleton.lengths, lengths.shape), atol=1e-5)


def test_beat_accent_puts_the_slow_moments_on_the_beats_and_feeds_back_the_model_pose():
    """Output only (the model danced the same) and the dance's slowest frames move onto the beats."""
    meta = json.loads(DEFAULT_MODEL.with_suffix(".json").read_text())
    assert meta["beat_accent"]["depth"] > 0
    runs = {}
    for accent in ({"depth": 0.5}, False):
        runtime = DanceRuntime(DEFAULT_MODEL, beat_accent=accent, motion="generated")
        poses = dance(runtime, 600, "cha-cha", fire_every=12)
        runs[bool(accent)] = (poses, runtime.features.copy())
        assert runtime.beat_accent == (accent or None)
    (accented, accented_features), (plain, plain_features) = runs[True], runs[False]
    np.testing.assert_array_equal(accented_features, plain_features)

    def beat_over_offbeat_speed(poses):
        speed = np.linalg.norm(np.diff(poses, axis=0), axis=-1).mean(1)[50:]  # frame k -> k + 1
        since = (np.arange(len(speed)) + 51) % 12
        return speed[(since <= 1) | (since == 11)].mean() / speed[np.abs(since - 6) <= 1].mean()

    assert beat_over_offbeat_speed(accented) < 0.8 * beat_over_offbeat_speed(plain)


def test_foot_pin_plants_a_foot_keeps_bones_and_feeds_back_the_model_pose():
    """Output only (the model danced the same); with it, far fewer frames have both feet sliding."""
    from models.metrics import J, pfc

    meta = json.loads(DEFAULT_MODEL.with_suffix(".json").read_text())
    assert meta["foot_pin"]["max_stretch"] > 0
    runs = {}
    for pin in (True, False):
        runtime = DanceRuntime(DEFAULT_MODEL, foot_pin=pin, motion="generated")
        runs[pin] = (dance(runtime, 600, "tango"), runtime.features.copy())
        assert runtime.foot_pin == (meta["foot_pin"] if pin else None)
    (pinned, pinned_features), (free, free_features) = runs[True], runs[False]
    np.testing.assert_array_equal(pinned_features, free_features)

    def both_feet_sliding(poses):  # fraction of frames with both ankles moving > 5 mm horizontally
        ankles = poses[:, [J["L_ankle"], J["R_ankle"]]][:, :, [0, 2]]
        return float((np.linalg.norm(np.diff(ankles, axis=0), axis=-1).min(1) > 0.005).mean())

    assert both_feet_sliding(pinned) < 0.75 * both_feet_sliding(free)
    assert pfc(pinned) < pfc(free)
    skeleton = DanceRuntime(DEFAULT_MODEL).skeleton
    lengths = np.linalg.norm(link_vectors(pinned, skeleton), axis=-1)
    np.testing.assert_allclose(lengths, np.broadcast_to(skeleton.lengths, lengths.shape), atol=1e-5)


def test_replay_block_size_does_not_change_the_dance():
    """`--fast` reads big blocks (FileSource.FAST_BLOCK); the live path reads small ones: same dance."""
    import io

    from models.generate import dance_to_audio
    from realtime.groove import demo_groove_wav

    wav = demo_groove_wav(44100, 12.0).getvalue()
    runs = [dance_to_audio(io.BytesIO(wav), DanceRuntime(), "waltz", 0, block_size=size)
            for size in (1024, FileSource.FAST_BLOCK)]
    (small, small_beats), (big, big_beats) = runs
    assert small.shape == big.shape == (300, 21, 3)
    np.testing.assert_array_equal(small, big)
    assert small_beats == big_beats
