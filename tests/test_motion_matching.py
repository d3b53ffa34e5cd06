"""Motion matching: the database, the matcher's beat alignment, seamless switches, controls, variety."""

from __future__ import annotations

import json

import numpy as np
import pytest
import soundfile as sf

from conftest import shared_path
from models import metrics as M
from realtime.dance import BeatPhase, DanceModelError, DanceRuntime
from realtime.dance.motion_db import DEFAULT_DATABASE, MotionDatabase, MotionDatabaseError

FPS = 25


def dance(runtime, frames, style, energy=1.0, period_frames=12, seed=0, record=None):
    mel = np.random.default_rng(seed).normal(-3, 2, (frames, 80)).astype(np.float32)
    out = []
    for k in range(frames):
        since = k % period_frames
        beat = BeatPhase(since == 0, since / period_frames, period_frames / FPS)
        out.append(runtime.step(mel[k], beat, style(k) if callable(style) else style, energy))
        if record is not None:
            record.append(runtime.matcher.source)
    return np.stack(out)


@pytest.fixture(scope="module")
def runtime():
    return DanceRuntime(motion="matched")


def test_shipped_database_is_train_only_and_checked_on_load(tmp_path):
    meta = json.loads(DEFAULT_DATABASE.with_suffix(".json").read_text())
    assert DEFAULT_DATABASE.stat().st_size <= 30e6
    assert meta["build_command"].startswith("python -m models.build_motion_db")
    assert meta["git_revision"] and meta["data_hash"]
    with open(shared_path("data", "tang2018", "manifest.csv")) as handle:
        import csv
        splits = {row["id"]: row["split"] for row in csv.DictReader(handle)}
    assert {splits[i] for i in meta["dance_ids"]} == {"train"}
    from models.data import data_hash, resolve_data_dir
    assert meta["data_hash"] == data_hash(resolve_data_dir(None))
    copy = tmp_path / "db.npz"
    copy.write_bytes(DEFAULT_DATABASE.read_bytes()[:-100] + b"\0" * 100)
    copy.with_suffix(".json").write_text(DEFAULT_DATABASE.with_suffix(".json").read_text())
    with pytest.raises(DanceModelError, match="sha256") as error:
        DanceRuntime(motion="matched", database=copy)
    assert "\n" not in str(error.value)
    with pytest.raises(DanceModelError, match="not found"):
        DanceRuntime(motion="matched", database=tmp_path / "absent.npz")
    older = tmp_path / "older.npz"  # a database of the format before (no motion numbers)
    older.write_bytes(DEFAULT_DATABASE.read_bytes())
    older.with_suffix(".json").write_text(json.dumps(dict(meta, format="choreo-motion-db-v1")))
    with pytest.raises(DanceModelError, match="rebuild it with `python -m models.build_motion_db`") as error:
        DanceRuntime(motion="matched", database=older)
    assert "\n" not in str(error.value)
    broken = MotionDatabase.load(DEFAULT_DATABASE)  # a motion number that is no clip, sha256 and all
    broken.beat_copy = broken.beat_copy.copy()
    broken.beat_copy[5] = len(broken.beat_copy)
    broken.save(tmp_path / "broken.npz")
    with pytest.raises(DanceModelError, match="wrong array shapes"):
        DanceRuntime(motion="matched", database=tmp_path / "broken.npz")


def test_database_build_is_deterministic(tmp_path):
    from models.build_motion_db import build
    from models.data import resolve_data_dir

    root = resolve_data_dir(shared_path("data", "tang2018"))
    paths = []
    for name in ("a", "b"):
        db = build(root, ids=["C_1", "W_1"])
        db.meta["git_revision"] = "same"
        paths.append(tmp_path / f"{name}.npz")
        db.save(paths[-1])
    assert paths[0].read_bytes() == paths[1].read_bytes()
    db = MotionDatabase.load(paths[0])
    assert db.dance_ids == ["C_1", "W_1"] and len(db.beat_frame) > 100
    # feet on the floor: the lowest foot joint is where the capture had it
    from realtime.pose import decode, Skeleton
    played = decode(db.features[db.dance_of_frame == 0], Skeleton(lengths=db.meta["link_lengths"]))
    captured = np.load(root / "motion" / "C_1.npy")
    feet = [13, 14, 15, 18, 19, 20]
    gap = np.abs(played[:, feet, 1].min(1) - captured[:, feet, 1].min(1))
    assert np.median(gap) < 0.01 and M.feet_off_floor(played) == 0.0
    with pytest.raises(MotionDatabaseError):
        MotionDatabase.load(tmp_path / "absent.npz")


def test_copies_of_one_captured_motion_share_a_number():
    """Clips of one style with the same start and end poses are one motion, and so is a chain of
    them; another style, or another end, is another; the shipped database counts its motions."""
    from realtime.dance.motion_db import COPY_TOLERANCE, POSE_DIMS, copy_groups

    rng = np.random.default_rng(0)
    start, end = rng.normal(size=(6, POSE_DIMS)), rng.normal(size=(6, POSE_DIMS))
    start[1], end[1] = start[0] + 0.5 * COPY_TOLERANCE, end[0]        # a copy of clip 0
    start[2], end[2] = start[1] + 0.9 * COPY_TOLERANCE, end[1]        # a copy of the copy
    start[3], end[3] = start[0], end[0] + 3 * COPY_TOLERANCE          # same start, another end
    start[4], end[4] = start[0], end[0]                               # the same, in another style
    style = np.array([0, 0, 0, 0, 1, 0])
    assert copy_groups(start, end, style).tolist() == [0, 0, 0, 3, 4, 5]
    db = MotionDatabase.load(DEFAULT_DATABASE)
    assert len(np.unique(db.beat_copy)) == db.meta["motions"] < len(db.beat_copy)
    assert (db.beat_style == db.beat_style[db.beat_copy]).all()  # a motion's number is a clip of it


def test_clip_beats_land_on_the_trackers_beats_of_a_click_track(tmp_path):
    """Through the show's engine: on each frame where the tracker fires, the database frame played
    is as far past one of the clip's own beats (or, for a clip at half time, half-beats) as the
    tracker's predicted beat is behind this frame (its phase), within one frame."""
    from realtime.audio import FileSource
    from realtime.engine import Engine

    rate, seconds = 22050, 20.0
    t = np.arange(int(seconds * rate)) / rate
    signal = 0.05 * np.sin(2 * np.pi * 220 * t)
    for beat in np.arange(0.25, seconds, 60 / 116):
        i = int(beat * rate)
        signal[i:i + 400] += 0.8 * np.exp(-np.arange(len(signal[i:i + 400])) / 60.0)
    path = tmp_path / "click.wav"
    sf.write(str(path), signal.astype(np.float32), rate)
    runtime = DanceRuntime(motion="matched")
    runtime.reset(0)
    seen = []

    class Probe:
        def process(self, frame) -> None:
            seen.append((frame.beat_index is not None, frame.phase, 60.0 / max(frame.bpm, 1.0),
                         runtime.matcher.source[1], runtime.matcher._level))

    source = FileSource(path, realtime=False)
    Engine(source, runtime, fps=FPS, style="waltz", sinks=[Probe()]).run()
    source.close()
    beats = runtime.matcher.db.beat_frame
    checked = 0
    for k, (fired, phase, period, x, level) in enumerate(seen):
        if not fired or k < 3 * FPS:  # after lock-on
            continue
        at = np.searchsorted(beats, x, side="right") - 1  # the clip beat x is in; at half time
        grid = min(level, 1.0) * (beats[at + 1] - beats[at])  # (level 1/2) every other live beat
        past_beat = (x - beats[at]) % grid                     # falls half-way through a clip beat
        past_beat -= grid if past_beat > grid / 2 else 0.0     # db frames past the nearest
        behind = (phase - (phase > 0.5)) * period * FPS               # frames past the live beat
        assert abs(past_beat - behind) <= 1.0, (k, past_beat, behind, level)
        checked += 1
    assert checked > 20


def test_a_forced_switch_is_no_jump(runtime):
    """A style change switches clips at once, mid-beat; across the join the pose moves, and its
    velocity changes, no more than the captured dances' do from one frame to the next (what the
    new clip does a few frames later is captured motion: a cha-cha kick can outpace a waltz).
    Six seeds, six joins: none beyond the captured dances' 99.9th percentile, and the typical one
    well inside their 99.5th."""
    captured = [np.load(shared_path("data", "tang2018", "motion", f"{i}.npy")) for i in ("W_1", "C_1")]
    real = {order: np.concatenate([np.linalg.norm(np.diff(c, order, axis=0), axis=-1).max(1)
                                   for c in captured]) for order in (1, 2)}
    joins = {1: [], 2: []}
    for seed in range(6):
        runtime.reset(seed)
        switches, styles, poses = [], [], []
        mel = np.zeros(80, np.float32)
        for k in range(300):
            style = "waltz" if k < 150 else "cha-cha"
            poses.append(runtime.step(mel, BeatPhase(k % 12 == 0, (k % 12) / 12, 0.48), style))
            switches.append(runtime.matcher.switches)
            styles.append(runtime.matcher.db.meta["dance_styles"][runtime.matcher.source[0]])
        poses = np.stack(poses)
        assert set(styles[:150]) == {"waltz"} and set(styles[175:]) == {"cha-cha"}
        switch = next(k for k in range(150, 175) if switches[k] > switches[k - 1])
        assert switch % 12 not in (0, 11)  # mid-beat: a control change does not wait for the beat
        for order in (1, 2):  # position, then velocity: poses[switch] is the first frame after the join
            change = np.linalg.norm(np.diff(poses, order, axis=0), axis=-1).max(1)
            joins[order].append(change[switch - order:switch + 1].max())
    for order in (1, 2):
        assert max(joins[order]) <= np.percentile(real[order], 99.9), (order, joins[order])
        assert np.median(joins[order]) <= 0.7 * np.percentile(real[order], 99.5), (order, joins[order])


def test_style_and_energy_choose_the_clips(runtime):
    db = runtime.matcher.db
    for style in ("cha-cha", "tango"):
        runtime.reset(0)
        sources: list = []
        dance(runtime, 250, style, record=sources)
        styles = {db.meta["dance_styles"][d] for d, _ in sources[10:]}
        assert styles == {style}
    lively = {}
    for energy in (0.3, 1.8):
        runtime.reset(0)
        sources = []
        poses = dance(runtime, 500, "waltz", energy=energy, record=sources)
        clips = {int(np.searchsorted(db.beat_frame, x, side="right") - 1) for _, x in sources}
        lively[energy] = (float(db.beat_energy[list(clips)].mean()), M.limb_speed(poses))
    assert lively[1.8][0] > lively[0.3][0] + 0.3  # livelier clips chosen, not only scaled
    assert lively[1.8][1] > lively[0.3][1]


def test_ten_minutes_neither_freeze_nor_loop(runtime):
    """10 minutes on one beat: no freeze, no verbatim copy of one training dance over 8 s, and no
    captured motion (a clip, or its copy in another dance) played again within a minute."""
    from models.evaluate import longest_copy_s, motion_repeats

    runtime.reset(1)
    sources: list = []
    poses = dance(runtime, 10 * 60 * FPS, None, record=sources, period_frames=13)
    assert np.isfinite(poses).all()
    assert M.freeze_rate(poses) == 0.0
    assert longest_copy_s(sources) <= 8.0
    starts, comebacks = motion_repeats(sources, runtime.matcher.db)
    assert starts > 10 * 60 * FPS / 13 / 2  # a new captured motion at least every other beat
    assert comebacks == 0, "a captured motion came back within a minute"
    body = poses - poses[:, :1]
    minute = 60 * FPS
    speeds = [M.mean_joint_speed(body[i:i + minute]).mean() for i in range(0, len(body), minute)]
    assert min(speeds) > 0.5 * max(speeds)  # it keeps dancing, minute after minute


def test_motion_repeats_counts_a_motion_back_on_screen_within_the_window(runtime):
    """A comeback is a captured motion (a copy in another dance counts) starting again within 60 s
    of its last start, after 0.5 s or more off screen; a re-entry under 0.5 s, or one after a
    minute, is not."""
    from models.evaluate import motion_repeats

    db = runtime.matcher.db
    first = 0
    copy = next(i for i in range(len(db.beat_copy)) if db.beat_copy[i] == db.beat_copy[first]
                and db.beat_dance[i] != db.beat_dance[first])  # the same capture in another dance
    other = next(i for i in range(len(db.beat_copy)) if db.beat_copy[i] != db.beat_copy[first])
    shown = lambda clip, frames: [(int(db.beat_dance[clip]), float(db.beat_frame[clip]))] * frames
    assert motion_repeats(shown(first, 10) + shown(other, 5 * FPS) + shown(copy, 10), db) == (3, 1)
    assert motion_repeats(shown(first, 10) + shown(other, 5) + shown(first, 10), db) == (3, 0)
    assert motion_repeats(shown(first, 10) + shown(other, 60 * FPS) + shown(first, 10), db) == (3, 0)


def test_clip_beats_come_back_onto_the_live_beats_after_the_tracker_changes_level():
    """A tango heard at half tempo (62.5 BPM), then the tracker doubles to 125 with its new beats on
    the old half beats: within two live beats the clips' own beats are on the new live beats again
    (before, the clips kept the old phase, half a beat off, for the rest of the song)."""
    dancer = DanceRuntime(motion="matched")
    dancer.reset(0)
    matcher, mel = dancer.matcher, np.zeros(80, np.float32)
    beats = matcher.db.beat_frame
    off = []
    for k in range(30 * FPS):
        slow, since = k < 10 * FPS, (k % 24 if k < 10 * FPS else (k - 6) % 12)
        period = 24 if slow else 12
        dancer.step(mel, BeatPhase(since == 0, since / period, period / FPS), "tango")
        if k < 10 * FPS + 2 * 12:
            continue
        x, clip = matcher.source[1], int(np.searchsorted(beats, matcher.source[1] + 1e-6) - 1)
        u = (x - beats[clip]) / (beats[clip + 1] - beats[clip])     # place in the clip, 0..1
        per_clip_beat = 1.0 / matcher._level                         # live beats per clip beat
        grid = min(per_clip_beat, 1.0)
        error = ((u * per_clip_beat - since / period) / grid + 0.5) % 1.0 - 0.5
        off.append(abs(error) * grid)
    assert np.percentile(off, 95) < 0.1, np.percentile(off, [50, 95])


def test_clips_start_on_the_beat_of_the_bar_the_tracker_hears(runtime):
    """With the tracker's bar (3/4 here), a waltz clip with bar annotations starts on the same beat
    of its bar as the live beat it starts on; without the bar term, far less often (chance is a
    third, but a dance played on keeps the bar it happened to start on, so the samples come in runs:
    0.54 with the beat term's long stretches, 0.33-0.5 before it)."""
    from realtime.dance.matcher import MatchWeights

    def matched_bars(weights):
        dancer = DanceRuntime(motion="matched", match_weights=weights)
        dancer.reset(0)
        db, mel = dancer.matcher.db, np.zeros(80, np.float32)
        hits = []
        for k in range(3000):
            beat, since = divmod(k, 17)  # 88 BPM, a slow waltz
            dancer.step(mel, BeatPhase(since == 0, since / 17, 0.68, beat % 3 == 0, beat % 3 + 1, 3),
                        "waltz")
            clip = dancer.matcher.clip
            if since == 1 and db.beat_bar[clip] > 0:  # the clip that started on this beat
                hits.append(db.beat_bar[clip] == beat % 3 + 1)
        return float(np.mean(hits)), len(hits)

    with_bar, count = matched_bars(MatchWeights())
    without, _ = matched_bars(MatchWeights().without("bar"))
    assert count > 50 and with_bar > 0.9 and without < with_bar - 0.3, (count, with_bar, without)


def test_the_planners_estimated_finalists_choose_as_exact_pricing_would(runtime, monkeypatch):
    """The decision prices the planner's L1 only for the clips its L2 estimate ranks best: over a
    dance, the clip chosen is the one pricing every clip exactly would choose."""
    import realtime.dance.matcher as matcher_module

    runtime.reset(5)
    matcher, mel = runtime.matcher, np.random.default_rng(1).normal(-3, 2, (900, 80)).astype(np.float32)
    agree = checked = 0
    for k in range(900):
        runtime.step(mel[k], BeatPhase(k % 12 == 0, (k % 12) / 12, 0.48), None)
        if k % 29 == 0 and k > 30:
            args = (runtime._style, 1.0, runtime._music.process(mel[k]), runtime.planner.proposal, 0.48)
            state = matcher._rng.bit_generator.state
            estimated, _ = matcher.costs(*args)
            matcher._rng.bit_generator.state = state
            monkeypatch.setattr(matcher_module, "PLANNER_FINALISTS", 10 ** 9)
            exact, _ = matcher.costs(*args)
            monkeypatch.setattr(matcher_module, "PLANNER_FINALISTS", 512)
            matcher._rng.bit_generator.state = state
            agree += int(np.argmin(estimated) == np.argmin(exact))
            checked += 1
    assert checked >= 25 and agree >= checked - 1


def test_a_broken_beat_or_frame_does_not_stop_the_matched_dance(runtime):
    """NaN/inf beat phase or period, NaN mel frames, a NaN planner proposal: the dance goes on."""
    runtime.reset(0)
    mel = np.zeros(80, np.float32)
    poses = [runtime.step(mel, BeatPhase(k % 12 == 0, (k % 12) / 12, 0.48), "waltz") for k in range(30)]
    poses.append(runtime.step(mel, BeatPhase(True, float("nan"), float("inf")), "waltz"))
    poses.append(runtime.step(np.full(80, np.nan, np.float32), BeatPhase(False, 0.5, float("nan")), "waltz"))
    runtime.planner.proposal[:] = np.nan
    poses += [runtime.step(mel, BeatPhase(k % 12 == 0, (k % 12) / 12, 0.48), "waltz") for k in range(60)]
    poses = np.stack(poses)
    assert np.isfinite(poses).all()
    assert np.linalg.norm(np.diff(poses[-30:], axis=0), axis=-1).mean() > 1e-3  # still dancing
