"""Evaluate dance models side by side: `python -m models.evaluate [--model SPEC ...]`.

Every model row is generated from the music alone through the live path (models.generate). Rows on
the valid split: ground truth, the train-vs-valid real-data floor, a mean pose, nearest-neighbour
retrieval from train by music, then per model: with bank / generated / no anchors, and fed another
valid song (the control that shows the dance follows the music). `--audio-dir` adds the same rows on
any folder of audio (beats from `<name>.beats` if present). Also a long run (default 10 min) and the
step-cost benchmark per model. Writes JSON + markdown and stores the headline metrics in each
evaluated model's JSON (at its default temperature).

SPEC: `models/x.onnx`, `models/x.onnx@0.5` (a sampling model at temperature 0.5; `@0.5,iid` draws
its noise independently every frame, the sampling ablation; `,noguard` turns the stall guard off,
`,raw` the output smoothing, `,noaccent` the beat accent, `,accent` the model's beat accent on the
matched path (off there by default), `,nopin` the foot pinning),
or a per-style set
`models/x_per_style.json` (one model per style, Follow the Music's per-style weights), also with
`@T`. Repeat `--model` to compare in one run.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from dataclasses import dataclass, field
from dataclasses import fields as dataclass_fields
from pathlib import Path

import numpy as np
import soundfile as sf

from models import metrics as M
from models.data import DataMissing, load_dances, resolve_data_dir, style_vector
from models.generate import dance_to_audio
from realtime.dance import DEFAULT_MODEL, DanceModelError, DanceRuntime
from realtime.dance.matcher import REUSE_WINDOW_S, MatchWeights
from realtime.dance.motion_db import DEFAULT_DATABASE, MotionDatabase, MotionDatabaseError
from realtime.dance.planner import load_metadata
from realtime.pose import Skeleton, decode, rotation_y

FPS = 25
EVAL_DIR = Path(__file__).resolve().parents[1] / "docs" / "evaluation"  # beside the docs that quote them
AUDIO_SUFFIXES = (".wav", ".flac", ".ogg", ".mp3")


def with_style(dance: dict, style: str) -> dict:
    """A real dance's row entry with its one style as per-frame style weights."""
    return dict(dance, style_weights=np.tile(style_vector(style), (len(dance["positions"]), 1)))


def summarise(dances: list[dict], reference_k: np.ndarray, reference_g: np.ndarray, skeleton,
              reference_styles: np.ndarray | None = None) -> dict:
    """Metrics of a row; each dance dict has positions, beats (s) and, where known, style_weights
    [frames, S] (what it was asked to dance); with `reference_styles` [N_ref, S] the style-matched
    FIDs weigh the reference clips to the row's style mix."""
    clip_list = [c for d in dances for c in M.clips(d["positions"])]
    feats_k = np.stack([M.kinetic_features(c) for c in clip_list])
    feats_g = np.stack([M.geometric_features(c) for c in clip_list])
    matched_k = matched_g = float("nan")
    if reference_styles is not None and all("style_weights" in d for d in dances):
        mix = np.stack([c.mean(0) for d in dances for c in M.clips(d["style_weights"])])
        weights = M.style_matched_weights(reference_styles, mix)
        if weights.sum() > 0:  # (none where the row dances only styles the reference lacks)
            matched_k = M.frechet_distance(feats_k, reference_k, weights)
            matched_g = M.frechet_distance(feats_g, reference_g, weights)
    per = lambda fn: float(np.nanmean([fn(d) for d in dances]))
    periods = [M.dominant_period_beats(d["positions"], float(np.median(np.diff(d["beats"]))))
               for d in dances]
    periods = np.asarray([p for p in periods if np.isfinite(p)])
    return {
        "FID_k": M.frechet_distance(feats_k, reference_k),
        "FID_g": M.frechet_distance(feats_g, reference_g),
        "FID_k_style_matched": matched_k, "FID_g_style_matched": matched_g,
        "Div_k": M.diversity(feats_k, reference_k), "Div_g": M.diversity(feats_g, reference_g),
        "BAS": per(lambda d: M.beat_align_score(d["positions"], d["beats"])),
        "BAS_half_beat_shift": per(lambda d: M.beat_align_score(d["positions"],
                                                                M.half_beat_shift(d["beats"]))),
        "PFC": per(lambda d: M.pfc(d["positions"])),
        "foot_skating": per(lambda d: M.foot_skating_ratio(d["positions"])),
        "bone_length_error": per(lambda d: M.bone_length_error(d["positions"], skeleton.parents,
                                                               np.asarray(skeleton.lengths))),
        "freeze_rate": per(lambda d: M.freeze_rate(d["positions"])),
        "mean_joint_speed": per(lambda d: float(M.mean_joint_speed(d["positions"]).mean())),
        "limb_speed": per(lambda d: M.limb_speed(d["positions"])),
        "hand_speed": per(lambda d: M.hand_speed(d["positions"])),
        "feet_off_floor": per(lambda d: M.feet_off_floor(d["positions"])),
        "peak_acceleration": per(lambda d: M.peak_acceleration(d["positions"])),
        "longest_copy_s": max([c for c in (d.get("longest_copy_s", float("nan")) for d in dances)
                               if np.isfinite(c)], default=float("nan")),
        "motion_comebacks_pct": 100.0 * sum(d["motion_comebacks"] for d in dances) /
        max(sum(d["motion_starts"] for d in dances), 1) if all("motion_starts" in d for d in dances)
        else float("nan"),
        "acf_period_beats_median": float(np.median(periods)) if len(periods) else float("nan"),
        "acf_period_near_integer_beats": float(np.mean(np.abs(periods - np.round(periods)) < 0.15))
        if len(periods) else float("nan"),
        "clips": len(clip_list),
    }


def database_dances(train, path: Path = DEFAULT_DATABASE) -> list[dict]:
    """The motion database's own dances, played straight through forward kinematics: the best
    any output on the fixed skeleton can score (it has no marker noise, and mean bone lengths)."""
    try:
        db = MotionDatabase.load(path)
    except MotionDatabaseError:
        return []
    skeleton = Skeleton(lengths=db.meta["link_lengths"])
    beats = {d.id: d.beats for d in train}
    styles = {d.id: d.style for d in train}
    return [with_style({"positions": decode(db.features[db.dance_of_frame == i], skeleton),
                        "beats": beats[name]}, styles[name])
            for i, name in enumerate(db.dance_ids) if name in beats]


def mean_pose_dance(train, skeleton, frames: int, rng) -> np.ndarray:
    features = np.concatenate([d.features for d in train]).mean(0)
    static = decode(np.repeat(features[None], frames, 0) * np.r_[np.ones(61), np.zeros(3)], skeleton)
    return static + rng.normal(0.0, 0.001, static.shape).astype(np.float32)


def music_windows(mel: np.ndarray, width: int) -> np.ndarray:
    n = len(mel) // width
    w = mel[:n * width].reshape(n, width, -1)
    return np.concatenate([w.mean(1), w.std(1)], 1)


def retrieval_dance(target_mel, style, train, width: int = 100, blend: int = 8) -> np.ndarray:
    """Per 4 s window, the train motion of the same style whose music is nearest (mel mean/std),
    turned and moved to continue where the previous window ended, seams cross-faded over 8 frames."""
    pool = [d for d in train if d.style == style] or train
    keys, owners = [], []
    for d in pool:
        k = music_windows(d.mel, width)
        keys.append(k)
        owners += [(d, i) for i in range(len(k))]
    keys = np.concatenate(keys)
    mean, std = keys.mean(0), keys.std(0) + 1e-6
    z = (keys - mean) / std
    out: list[np.ndarray] = []
    for q in music_windows(target_mel, width):
        dance, i = owners[int(np.argmin(((z - (q - mean) / std) ** 2).sum(1)))]
        segment = dance.positions[i * width:(i + 1) * width].astype(np.float64)
        if out:
            last = out[-1][-1]
            turn = M.facing(last[None])[0] - M.facing(segment[:1])[0]
            pivot = segment[0, 0] * np.array([1.0, 0.0, 1.0])
            segment = (segment - pivot) @ rotation_y(np.asarray(turn)).T + last[0] * np.array([1, 0, 1])
            fade = np.linspace(0.0, 1.0, blend + 2)[1:-1, None, None]
            segment[:blend] = (1 - fade) * last + fade * segment[:blend]
        out.append(segment)
    motion = np.concatenate(out).astype(np.float32) if out else np.zeros((0, 21, 3), np.float32)
    tail = len(target_mel) - len(motion)
    return np.concatenate([motion, np.repeat(motion[-1:], tail, 0)]) if tail > 0 else motion


STYLE_SET_FORMAT = "choreo-dance-style-set-v1"


@dataclass
class Candidate:
    """One model configuration under evaluation: a step model, or one per style, at a temperature."""

    spec: str
    models: dict[str, Path]          # style -> step model; "*" = one model for every style
    temperature: float | None = None
    smooth: bool = True
    guard: bool = True
    output_smoothing: bool = True
    beat_accent: bool | str = True   # "model": the model's own accent settings, on either path
    foot_pin: bool = True
    motion: str = "matched"
    weights: MatchWeights = MatchWeights()
    database: Path = DEFAULT_DATABASE  # the matched path's motion database
    _runtimes: dict = field(default_factory=dict)

    @classmethod
    def parse(cls, spec: str) -> "Candidate":
        path_text, _, options = spec.partition("@")
        temp, *flags = options.split(",")
        try:
            temperature = float(temp) if temp else None
        except ValueError:
            raise DanceModelError(f"bad temperature in model spec {spec!r} (use PATH@0.7)") from None
        terms = [f.name for f in dataclass_fields(MatchWeights)]
        known = ["gen", "iid", "noguard", "raw", "noaccent", "accent", "nopin"] + [f"no{t}" for t in terms]
        unknown = set(flags) - set(known)
        if unknown:
            raise DanceModelError(f"bad option {sorted(unknown)[0]!r} in model spec {spec!r} "
                                  f"(known: {', '.join(known)})")
        smooth, guard, output = "iid" not in flags, "noguard" not in flags, "raw" not in flags
        accent = False if "noaccent" in flags else "model" if "accent" in flags else True
        pin = "nopin" not in flags
        motion = "generated" if "gen" in flags else "matched"
        weights = MatchWeights().without(*[t for t in terms if f"no{t}" in flags])
        extra = (motion, weights)
        path = Path(path_text)
        if path.suffix == ".json":
            try:
                data = json.loads(path.read_text())
            except (OSError, ValueError) as error:
                raise DanceModelError(f"cannot read style set {path}: {error}") from None
            if data.get("format") != STYLE_SET_FORMAT:
                raise DanceModelError(f"{path} is not a {STYLE_SET_FORMAT} file")
            return cls(spec, {k: path.parent / v for k, v in data["models"].items()}, temperature,
                       smooth, guard, output, accent, pin, *extra)
        return cls(spec, {"*": path}, temperature, smooth, guard, output, accent, pin, *extra)

    @property
    def label(self) -> str:
        first = self.runtime("bank", None)
        name = Path(self.spec.partition("@")[0]).stem
        return name + (f" T={first.temperature:g}" if first.temperature is not None else "") + \
            ("" if self.smooth else " iid noise") + ("" if self.guard else " no stall guard") + \
            ("" if self.output_smoothing else " unsmoothed") + ("" if self.beat_accent else " no accent") + \
            (" accent" if self.beat_accent == "model" else "") + \
            ("" if self.foot_pin else " no foot pin") + \
            (" matched" + "".join(f" no {f.name}" for f in dataclass_fields(MatchWeights)
                                  if getattr(self.weights, f.name) == 0)
             if self.motion == "matched" else " generative")

    @property
    def default_path(self) -> Path:
        return self.models.get("*") or self.models.get("waltz") or next(iter(self.models.values()))

    def runtime(self, mode: str, style: str | None) -> DanceRuntime:
        path = self.models.get("*") or (self.models[style] if style else self.default_path)
        key = (mode, path)
        if key not in self._runtimes:
            self._runtimes[key] = DanceRuntime(path, anchor_mode=mode, temperature=self.temperature,
                                               smooth=self.smooth, stall_guard=self.guard,
                                               output_smoothing=self.output_smoothing,
                                               beat_accent=load_metadata(path).get("beat_accent") or False
                                               if self.beat_accent == "model" else self.beat_accent,
                                               foot_pin=self.foot_pin, motion=self.motion,
                                               database=self.database, match_weights=self.weights)
        return self._runtimes[key]


def longest_copy_s(sources: list[tuple[int, float]]) -> float:
    """Longest stretch, in seconds, over which the matcher played one training dance straight on
    (each frame 0..3 database frames after the one before, in the same dance)."""
    best = run = 0
    for (dance, x), (dance_before, x_before) in zip(sources[1:], sources[:-1]):
        run = run + 1 if dance == dance_before and 0.0 < x - x_before < 3.0 else 0
        best = max(best, run)
    return (best + 1) / FPS if sources else float("nan")


def motion_repeats(sources: list[tuple[int, float]], db: MotionDatabase,
                   window_s: float = REUSE_WINDOW_S, gap_s: float = 0.5) -> tuple[int, int]:
    """(captured motions started, of them comebacks): a comeback is a motion (the database's
    `beat_copy`: the dances reuse capture across files) that starts on screen within `window_s`
    of its last start (the matcher's reuse window) after at least `gap_s` off screen: what an
    audience sees as a move repeated. (Back within 0.5 s is the clip playing re-entered at a
    switch, not a repeat.)"""
    frames = np.asarray([x for _, x in sources], np.float64)
    clips = np.clip(np.searchsorted(db.beat_frame, frames, side="right") - 1, 0, len(db.beat_frame) - 1)
    motions = db.beat_copy[clips].tolist()
    last_start: dict[int, int] = {}
    last_shown: dict[int, int] = {}
    starts = comebacks = 0
    for frame, motion in enumerate(motions):
        if frame == 0 or motion != motions[frame - 1]:
            starts += 1
            if frame - last_start.get(motion, -10 ** 9) < window_s * FPS and \
                    frame - 1 - last_shown[motion] >= gap_s * FPS:
                comebacks += 1
            last_start[motion] = frame
        last_shown[motion] = frame
    return starts, comebacks


def generate_rows(candidate: Candidate, items, seeds: list[int], style_choice: str | None) -> dict[str, list[dict]]:
    """items: dicts with audio, beats, style, frames. Rows: matched, the model fed the next item's
    song (scored against this item's beats: the control that shows the dance follows the music);
    the generative path adds its other anchor modes. `style_choice` None = the show's default
    style, "given" = the item's own style. Every item is danced once per seed and a row pools
    them: FID over a few clips moves a lot between seeds."""
    rows: dict[str, list[dict]] = {}
    label = candidate.label
    for seed in seeds:
        for i, item in enumerate(items):
            other = items[(i + 1) % len(items)]
            style = item["style"] if style_choice == "given" else style_choice
            runtime = lambda mode: candidate.runtime(mode, item["style"])
            if candidate.motion == "matched":
                plan = [(label, runtime("bank"), item["audio"]),
                        (f"{label} fed another song", runtime("bank"), other["audio"])]
            else:
                plan = [(f"{label} (bank anchors)", runtime("bank"), item["audio"]),
                        (f"{label} (generated anchors)", runtime("generated"), item["audio"]),
                        (f"{label}, no anchors", runtime("off"), item["audio"]),
                        (f"{label} fed another song", runtime("bank"), other["audio"])]
            for name, runtime_, audio in plan:
                sources: list = []
                styles: list = []
                poses, _ = dance_to_audio(audio, runtime_, style, seed, max_frames=item["frames"],
                                          sources=sources, styles=styles)
                repeat = 1
                while 0 < len(poses) < item["frames"]:  # a shorter other song: dance it again, looped
                    more, _ = dance_to_audio(audio, runtime_, style, seed + repeat,
                                             max_frames=item["frames"] - len(poses), styles=styles)
                    if not len(more):
                        break
                    more[..., [0, 2]] += poses[-1:, :1, [0, 2]] - more[:1, :1, [0, 2]]
                    poses = np.concatenate([poses, more])
                    repeat += 1
                entry = {"positions": poses, "beats": item["beats"],
                         "style_weights": np.asarray(styles, np.float32)[:len(poses)],
                         "longest_copy_s": longest_copy_s(sources) if sources else float("nan")}
                if sources:
                    entry["motion_starts"], entry["motion_comebacks"] = \
                        motion_repeats(sources, runtime_.matcher.db)
                rows.setdefault(name, []).append(entry)
    return rows


def styled_rows(candidate: Candidate, items, seeds: list[int], style_choices: list[str | None]) -> dict[str, list[dict]]:
    """generate_rows once per style choice; with several, each row's name says its `--style`."""
    if len(style_choices) == 1:
        return generate_rows(candidate, items, seeds, style_choices[0])
    return {f"{name} (--style {choice or 'default'})": dances for choice in style_choices
            for name, dances in generate_rows(candidate, items, seeds, choice).items()}


def long_run(runtime, audio_paths: list[Path], minutes: float, style: str, seed: int) -> dict:
    """Dance `minutes` of concatenated songs in one stream; check for explosion, collapse, drift."""
    signals, rate = [], None
    for path in audio_paths:
        signal, sr = sf.read(str(path), dtype="float32", always_2d=True)
        if rate is None:
            rate = sr
        if sr == rate:
            signals.append(signal.mean(1))
    song = np.concatenate(signals)
    need = int(minutes * 60 * rate)
    song = np.tile(song, need // len(song) + 1)[:need]
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "long.wav"
        sf.write(str(path), song, rate)
        began = time.time()
        sources: list = []
        poses, fired = dance_to_audio(path, runtime, style, seed, sources=sources)
        seconds = time.time() - began
    minute = 60 * FPS
    body = M.body_frame(poses)
    energy = [float(M.mean_joint_speed(body[i:i + minute]).mean())
              for i in range(0, len(poses) - minute + 1, minute)]
    extent = np.linalg.norm(poses - poses[:, :1], axis=-1).max()
    travel = np.linalg.norm(poses[:, 0, [0, 2]] - poses[:1, 0, [0, 2]], axis=-1)
    return {"minutes": round(len(poses) / FPS / 60, 2), "finite": bool(np.isfinite(poses).all()),
            "recoveries": runtime.recoveries, "stall_kicks": runtime.kicks,
            "max_joint_distance_from_pelvis_m": float(extent),
            "pelvis_height_range_m": [float(poses[:, 0, 1].min()), float(poses[:, 0, 1].max())],
            "max_travel_from_start_m": float(travel.max()),
            "motion_energy_per_minute_m_per_s": [round(e, 4) for e in energy],
            "energy_last_over_first": round(energy[-1] / energy[0], 3) if energy and energy[0] else None,
            "freeze_rate": M.freeze_rate(poses), "beats_fired": len(fired),
            "longest_copy_s": longest_copy_s(sources) if sources else None,
            **(dict(zip(("motion_starts", "motion_comebacks"), motion_repeats(sources, runtime.matcher.db)))
               if sources else {}),
            "clip_switches": runtime.matcher.switches if runtime.matcher is not None else None,
            "style": style or "the show's default",
            "generation_wall_s": round(seconds, 1)}


NOTES = """Definitions (21 marker joints, 25 fps, 20 s clips): FID_k on AIST++ kinetic features (per
joint mean horizontal and vertical kinetic energy and mean acceleration magnitude: 63-d); FID_g on 32
boolean Mueller-style relations defined on our joints in the body heading frame (models/metrics.py,
GEOMETRIC_NAMES), averaged over time; both z-scored with the reference set. "Style-matched": the
same with the reference clips weighted to the row's mix of styles (each clip's mean style weights;
real dances one-hot), so that a row dancing mostly rumba is compared with real rumba rather than
with all four styles (models.metrics.style_matched_weights); blank where a row has no styles.
Div = mean pairwise
distance in the same units. BAS = Bailando's variant (sigmas 5 and 3 frames at 60 fps scaled to 2.08
and 1.25 frames), music beats from the dataset / the folder's .beats; "BAS ½-beat" = the same motion
scored against beats moved by half a beat (the control: a dance that follows the beat loses score
there); on a folder of other music the row "fed another song" pools the same dances against
the same train reference, so only its BAS is a control and its FID and Div are blank. PFC = EDGE's foot-contact score (m/frame). skate = fraction of floor-contact frames (foot
< 10 cm) whose foot slides > 0.3 m/s. bone err = mean relative link-length deviation from the fixed
skeleton. freeze = fraction of 2 s windows with mean joint speed < 1 cm/s. limb speed = mean speed
of the joints relative to the pelvis (the body's own motion, without travel). "Motions back < 60 s"
= the share of captured motions started (the database's copy groups: the dances reuse capture
across files) that had started within the last 60 s and been off screen at least 0.5 s since
(models.evaluate.motion_repeats). ACF period = lag of the
highest autocorrelation peak of body-frame joint motion, in beats (real ballroom: 2 cha-cha/rumba,
3 waltz, 6 tango); "ACF ≈ int" = fraction of dances whose period is within 0.15 of a whole beat
count."""


def markdown_table(rows: dict[str, dict], title: str) -> str:
    cols = ["FID_k", "FID_g", "FID_k_style_matched", "FID_g_style_matched", "Div_k", "Div_g", "BAS", "BAS_half_beat_shift", "PFC", "foot_skating",
            "feet_off_floor", "peak_acceleration", "bone_length_error", "freeze_rate", "mean_joint_speed",
            "limb_speed", "hand_speed", "longest_copy_s", "motion_comebacks_pct", "acf_period_beats_median",
            "acf_period_near_integer_beats"]
    heads = ["FID_k", "FID_g", "FID_k style-matched", "FID_g style-matched", "Div_k", "Div_g", "BAS", "BAS ½-beat", "PFC", "skate", "feet up",
             "peak acc m/s²", "bone err", "freeze", "speed m/s", "limb speed m/s", "hand speed m/s",
             "longest copy s", "motions back < 60 s %", "ACF period (beats)", "ACF ≈ int"]
    lines = [f"**{title}**", "", "| row | " + " | ".join(heads) + " |",
             "|---|" + "---|" * len(heads)]
    for name, values in rows.items():
        lines.append(f"| {name} | " + " | ".join(f"{values[c]:.3f}" for c in cols) + " |")
    return "\n".join(lines)


def model_facts(candidate: Candidate, bench: dict) -> dict:
    """Step cost, size and training time of a candidate (the per-style set: summed / its waltz model)."""
    paths = sorted(set(candidate.models.values()))
    metas = [json.loads(p.with_suffix(".json").read_text()) for p in paths]
    return {"label": candidate.label, "step_median_ms": bench["step"]["median_ms"],
            "step_p99_ms": bench["step"]["p99_ms"],
            "parameters": int(sum(m["parameters"] for m in metas)),
            "onnx_mb": round(sum(p.stat().st_size for p in paths) / 1e6, 2),
            "train_minutes": round(sum(m.get("train_time_s") or 0 for m in metas) / 60, 1),
            "models": len(paths),
            **{k: v for k, v in bench.items() if k.startswith("speedup")}}


def facts_table(facts: list[dict]) -> str:
    lines = ["**Cost** (one onnxruntime thread, `python -m realtime.dance.bench` per model)", "",
             "| model | step median ms | step p99 ms | parameters | ONNX MB | training min (2 cores) |",
             "|---|---|---|---|---|---|"]
    for f in facts:
        lines.append(f"| {f['label']} | {f['step_median_ms']:.3f} | {f['step_p99_ms']:.3f} | "
                     f"{f['parameters']:,} | {f['onnx_mb']:.2f} | {f['train_minutes']:.1f} |")
    return "\n".join(lines)


def long_run_line(label: str, lr: dict) -> str:
    return (f"**Long run, {label}**: {lr['minutes']} min in one stream (valid songs looped, style "
            f"{lr['style']}): longest copy {lr['longest_copy_s']} s, clip switches {lr['clip_switches']}, "
            f"captured motions started {lr.get('motion_starts')}, of them back within "
            f"{REUSE_WINDOW_S:.0f} s {lr.get('motion_comebacks')}, "
            f"finite {lr['finite']}, recoveries {lr['recoveries']}, stall kicks {lr['stall_kicks']}, "
            f"max joint distance from pelvis "
            f"{lr['max_joint_distance_from_pelvis_m']:.2f} m, pelvis height "
            f"{lr['pelvis_height_range_m'][0]:.2f}–{lr['pelvis_height_range_m'][1]:.2f} m, freeze rate "
            f"{lr['freeze_rate']:.3f}, motion energy per minute "
            f"{lr['motion_energy_per_minute_m_per_s']} m/s (last/first {lr['energy_last_over_first']}), "
            f"max travel {lr['max_travel_from_start_m']:.1f} m.")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", action="append", default=None,
                   help="model SPEC (PATH.onnx, PATH.onnx@TEMPERATURE or a per-style set JSON); "
                        f"repeat to compare side by side (default {DEFAULT_MODEL.name})")
    p.add_argument("--data", default=None)
    p.add_argument("--audio-dir", action="append", default=[],
                   help="extra folder of audio (beats from *.beats); repeat for several")
    p.add_argument("--style", action="append", default=None,
                   help="the style every row dances: the show's default (no --style), 'given' (each "
                        "valid dance's own style; styles cycled over an audio folder) or a style/blend; "
                        "repeat to dance every model row once per style, side by side")
    p.add_argument("--long-minutes", type=float, default=10.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--seeds", type=int, default=1,
                   help="dance every song with this many seeds (seed, seed+1, ...) and pool the clips")
    p.add_argument("--out", default=None, help="JSON path (default: docs/evaluation/, beside the "
                   "docs that quote it: <first model>_eval.json, or comparison_eval.json for several)")
    p.add_argument("--database", type=Path, default=DEFAULT_DATABASE,
                   help="the matched path's motion database (default models/motion_db.npz; "
                        "`python -m models.build_motion_db --out` builds others)")
    p.add_argument("--no-store", action="store_true", help="do not write metrics into the model JSON")
    args = p.parse_args(argv)
    if args.seeds < 1:
        p.error("--seeds must be at least 1")
    style_choices = args.style or [None]
    args.style = style_choices[0]  # the long run and the folder labels follow the first
    specs = args.model or [str(DEFAULT_MODEL)]
    try:
        root = resolve_data_dir(args.data)
        candidates = [Candidate.parse(spec) for spec in specs]
        for candidate in candidates:
            candidate.database = args.database
        for candidate in candidates:
            for mode in ("bank", "generated", "off"):
                for style in candidate.models:
                    candidate.runtime(mode, None if style == "*" else style)
        train = load_dances(root, "train")
        valid = load_dances(root, "valid")
    except (DataMissing, DanceModelError, ValueError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    skeleton = candidates[0].runtime("bank", None).skeleton
    rng = np.random.default_rng(args.seed)
    seeds = list(range(args.seed, args.seed + args.seeds))
    began = time.time()
    results: dict = {"models": specs, "style": ", ".join(c or "the show's default" for c in style_choices), "command": "python -m models.evaluate " + " ".join(
        sys.argv[1:] if argv is None else argv), "fps": FPS, "clip_seconds": 20.0, "sets": {}}

    # -- valid split -----------------------------------------------------------------------------
    gt = [with_style({"positions": d.positions, "beats": d.beats}, d.style) for d in valid]
    ref_styles = np.stack([style_vector(d.style) for d in valid for _ in M.clips(d.positions)])
    ref_clips = [c for d in valid for c in M.clips(d.positions)]
    ref_k = np.stack([M.kinetic_features(c) for c in ref_clips])
    ref_g = np.stack([M.geometric_features(c) for c in ref_clips])
    items = [{"audio": root / "audio" / f"{d.id}.ogg", "beats": d.beats, "style": d.style,
              "frames": d.frames} for d in valid]
    database_rows = database_dances(train, args.database)
    rows = {"ground truth (valid)": gt,
            "real-data floor (train dances)": [with_style({"positions": d.positions, "beats": d.beats},
                                                          d.style) for d in train],
            "database floor (train dances played on the fixed skeleton)": database_rows,
            "mean pose (+1 mm jitter)": [{"positions": mean_pose_dance(train, skeleton, d.frames, rng),
                                          "beats": d.beats} for d in valid],
            "nearest-neighbour retrieval by music": [
                {"positions": retrieval_dance(d.mel, d.style, train), "beats": d.beats} for d in valid]}
    for candidate in candidates:
        rows.update(styled_rows(candidate, items, seeds, style_choices))
    table = {name: summarise(dances, ref_k, ref_g, skeleton, ref_styles) for name, dances in rows.items()}
    results["sets"]["valid"] = {"reference": "valid ground-truth clips", "rows": table}
    markdown = [markdown_table(table, f"Valid split ({len(valid)} dances, {len(ref_clips)} clips of "
                                      f"20 s; FID reference = valid ground truth)")]

    # -- any folder of audio -----------------------------------------------------------------------
    for folder in map(Path, args.audio_dir):
        files = sorted(f for f in folder.iterdir() if f.suffix.lower() in AUDIO_SUFFIXES)
        train_clips = [(c, d.style) for d in train for c in M.clips(d.positions)]
        tr_k = np.stack([M.kinetic_features(c) for c, _ in train_clips])
        tr_g = np.stack([M.geometric_features(c) for c, _ in train_clips])
        tr_styles = np.stack([style_vector(style) for _, style in train_clips])
        styles = candidates[0].runtime("bank", None).styles
        items = []
        for i, f in enumerate(files):
            info = sf.info(str(f))
            beats_file = f.with_suffix(".beats")
            beats = np.loadtxt(beats_file, ndmin=2)[:, 0] if beats_file.is_file() else None
            frames = int(info.frames * FPS // info.samplerate)
            items.append({"audio": f, "beats": beats, "style": styles[i % len(styles)],
                          "frames": frames})
        items = [it for it in items if it["beats"] is not None and len(it["beats"]) > 2]
        folder_rows = {"real-data floor (valid dances vs train)": gt,
                       "database floor (train dances played on the fixed skeleton)": database_rows,
                       "mean pose (+1 mm jitter)": [
                           {"positions": mean_pose_dance(train, skeleton, it["frames"], rng),
                            "beats": it["beats"]} for it in items]}
        for candidate in candidates:
            folder_rows.update(styled_rows(candidate, items, seeds, style_choices))
        folder_table = {n: summarise(d, tr_k, tr_g, skeleton, tr_styles) for n, d in folder_rows.items()}
        for name, row in folder_table.items():  # the same dances against the same train reference:
            if "fed another song" in name:      # only the BAS columns are a control here
                row.update(dict.fromkeys(("FID_k", "FID_g", "FID_k_style_matched", "FID_g_style_matched",
                                          "Div_k", "Div_g"), float("nan")))
        results["sets"][str(folder)] = {"reference": "train ground-truth clips",
                                        "styles": "cycled over files", "rows": folder_table}
        markdown.append(markdown_table(folder_table, f"{folder.name} ({len(items)} songs the model "
                                       f"never heard{', styles cycled' if args.style == 'given' else ''}; FID reference = train clips)"))

    # -- long run + cost per model ---------------------------------------------------------------
    from realtime.dance.bench import run as bench
    valid_audio = [root / "audio" / f"{d.id}.ogg" for d in valid]
    results["per_model"] = {}
    facts = []
    for candidate in candidates:
        entry: dict = {}
        if args.long_minutes > 0:
            runtime = candidate.runtime("bank", "waltz")
            runtime.planner.recoveries = runtime.planner.kicks = 0
            style = "waltz" if args.style == "given" else args.style
            entry["long_run"] = long_run(runtime, valid_audio, args.long_minutes, style, args.seed)
            markdown.append(long_run_line(candidate.label, entry["long_run"]))
        entry["bench"] = bench(quick=False, model_path=candidate.default_path,
                               temperature=candidate.temperature, motion=candidate.motion)
        entry["facts"] = model_facts(candidate, entry["bench"])
        facts.append(entry["facts"])
        results["per_model"][candidate.label] = entry
    markdown.append(facts_table(facts))
    results["evaluation_wall_s"] = round(time.time() - began, 1)
    default_out = EVAL_DIR / (candidates[0].default_path.stem + "_eval.json"
                              if len(candidates) == 1 else "comparison_eval.json")
    out = Path(args.out) if args.out else default_out
    out.parent.mkdir(parents=True, exist_ok=True)
    markdown.append(NOTES)
    out.write_text(json.dumps(results, indent=1))
    md_path = out.with_suffix(".md")
    md_path.write_text("\n\n".join(markdown) + "\n")
    if not args.no_store:
        for candidate in candidates:
            if candidate.temperature is not None or \
                    not (candidate.smooth and candidate.guard and candidate.output_smoothing
                         and candidate.beat_accent is True and candidate.foot_pin) \
                    or "*" not in candidate.models:
                continue  # store only what the model does at its own default settings
            meta_path = candidate.default_path.with_suffix(".json")
            meta = json.loads(meta_path.read_text())
            entry = results["per_model"][candidate.label]
            meta["metrics"] = {"valid": table.get(f"{candidate.label} (bank anchors)"),
                               "long_run": entry.get("long_run"), "bench": entry["bench"],
                               "evaluation": out.name}
            meta_path.write_text(json.dumps(meta, separators=(",", ":")))
    print("\n\n".join(markdown))
    print(f"\nwrote {out} and {md_path} in {results['evaluation_wall_s']} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
