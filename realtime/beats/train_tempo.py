"""Fit the tempo prior of ``TempoEstimator`` (the metrical level) on the shared annotated sets.

``python -m realtime.beats.train_tempo [--data DIR] [--hold-out dev|gtzan|tang] [--out PATH] [--l2 L2]
[--cross-validate FOLDS]``

Every clip of beats-dev, beats-gtzan and tang2018 train + valid is streamed through the live tracker,
block by block. Every 16th tempo update (0.74 s) from 2 s on, the tempo stage's log comb score per
tempo candidate and the features of its running mean of the sound (``sound_map``) are kept, with the
annotated local tempo (the median beat interval within 4 s either side): the candidates within 4 % of it
are the target. The
model is a softmax over the candidates of ``c * log comb + (a + w.z) u + (b + v.z) u^2`` (u = log2(bpm /
100), z the standardised sound features, clipped to +-2), fitted by L-BFGS with an L2 penalty on w and v, each clip
weighing the same; the prior is written divided by c (so the comb keeps weight 1) as JSON (default
``realtime/beats/tempo_model.json``). ``--hold-out SET`` leaves one set out, so that ``python -m
realtime.beats.evaluate --tempo-model PATH`` scores it unseen; ``--cross-validate K`` instead deals the
clips of all sets to K folds and prints the scores of every clip tracked with a prior fitted on the other
folds. The comb and the sound do not depend on the prior, so one pass gives the rows.
"""

from __future__ import annotations

import argparse
import functools
import json
import sys
from pathlib import Path

import numpy as np
from scipy.optimize import minimize

from realtime.beats.evaluate import SET_NAMES, Clip, blocks, score_fold, set_clips, shared_root, summarise
from realtime.beats.tracker import SOUND_LIMIT, TEMPO_MODEL, BeatTracker, TempoEstimator

SETS = {"dev": ("dev",), "gtzan": ("gtzan",), "tang": ("valid", "train")}
EVERY = 16  # tempo updates between kept rows
FROM_S = 2.0  # rows before this are left out (the autocorrelation is too young)
WINDOW_S = 4.0  # the local annotated tempo: beats within this either side
TARGET = 0.04  # candidates within 4 % of the annotated tempo are right
RIGHT = 0.08  # a row's chosen tempo within 8 % counts as the right level (as evaluate's)
NEUTRAL = {"u": [0.0] * (TempoEstimator.N_SOUND + 1), "u2": [0.0] * (TempoEstimator.N_SOUND + 1),
           "mean": [0.0] * TempoEstimator.N_SOUND, "scale": [1.0] * TempoEstimator.N_SOUND}
SOUND = ([f"onset share {i}" for i in range(4)] + [f"spectral shape {i}" for i in range(6)])


class RecordingTempo(TempoEstimator):
    """The tempo stage, keeping (hops pushed, log comb, sound features) every ``EVERY`` updates."""

    def __init__(self, frame_rate: float) -> None:
        super().__init__(frame_rate, model=NEUTRAL)
        self.rows: list[tuple[int, np.ndarray, np.ndarray]] = []
        self._updates = 0

    def update(self) -> float:
        period = super().update()
        self._updates += 1
        if self._updates % EVERY == 0 and self.sound is not None:
            self.rows.append((self._pushed, self.log_comb.copy(), self.sound))
        return period


def clip_rows(clip: Clip) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(log comb [n, candidates], sound features [n, 10], target mask [n, candidates], local bpm [n])."""
    tracker: BeatTracker | None = None
    for samples, start, rate in blocks(clip.audio):
        if tracker is None:
            tracker = BeatTracker(rate)
            tracker.tempo = RecordingTempo(tracker.frame_rate)
        tracker.process(samples, start)
    tempo = tracker.tempo
    reference = np.loadtxt(clip.beats, ndmin=1)
    keep = []
    local = []
    for index, (pushed, _, _) in enumerate(tempo.rows):
        at = pushed / tempo.frame_rate
        near = reference[np.abs(reference - at) < WINDOW_S]
        if at >= FROM_S and near.size > 2:
            keep.append(index)
            local.append(60.0 / float(np.median(np.diff(near))))
    if not keep:
        empty = np.zeros((0, tempo.bpms.size))
        return empty, np.zeros((0, TempoEstimator.N_SOUND)), empty.astype(bool), np.zeros(0)
    bpm = np.asarray(local)
    target = np.abs(np.log(tempo.bpms[None, :] / bpm[:, None])) <= np.log1p(TARGET)
    found = target.any(axis=1)  # an annotated tempo outside the candidates' range teaches nothing
    comb = np.stack([tempo.rows[i][1] for i in keep])[found]
    sound = np.stack([tempo.rows[i][2] for i in keep])[found]
    return comb, sound, target[found], bpm[found]


def fit(parts: list[tuple], log_tempo: np.ndarray, l2: float) -> tuple[np.ndarray, float, np.ndarray, np.ndarray]:
    """(weights [c, a, w..., b, v...], the fitted comb weight c, sound mean, sound scale)."""
    comb = np.concatenate([p[0] for p in parts])
    sound = np.concatenate([p[1] for p in parts])
    target = np.concatenate([p[2] for p in parts])
    weight = np.concatenate([np.full(len(p[0]), 1.0 / len(p[0])) for p in parts if len(p[0])])
    weight /= weight.sum()
    mean, scale = sound.mean(axis=0), sound.std(axis=0) + 1e-9
    z = np.concatenate([np.ones((len(sound), 1)), np.clip((sound - mean) / scale, -SOUND_LIMIT, SOUND_LIMIT)], axis=1)
    n = z.shape[1]
    square = log_tempo ** 2

    def loss(theta: np.ndarray) -> tuple[float, np.ndarray]:
        linear, quadratic = z @ theta[1:1 + n], z @ theta[1 + n:]
        score = theta[0] * comb + linear[:, None] * log_tempo + quadratic[:, None] * square
        score -= score.max(axis=1, keepdims=True)
        p = np.exp(score)
        p /= p.sum(axis=1, keepdims=True)
        right = (p * target).sum(axis=1)
        grad_score = (p - p * target / right[:, None]) * weight[:, None]
        penalty = theta.copy()
        penalty[[0, 1, 1 + n]] = 0.0  # the comb weight and the plain prior are not penalised
        gradient = np.concatenate([[float((grad_score * comb).sum())], z.T @ (grad_score @ log_tempo),
                                   z.T @ (grad_score @ square)])
        return float(-(weight * np.log(right + 1e-300)).sum() + 0.5 * l2 * penalty @ penalty), gradient + l2 * penalty

    start = np.zeros(1 + 2 * n)
    start[0], start[1 + n] = 1.0, -0.5  # the comb and a 1-octave prior at 100 BPM
    theta = minimize(loss, start, jac=True, method="L-BFGS-B").x
    return theta, float(theta[0]), mean, scale


def level_right(part: tuple, model: dict, bpms: np.ndarray, log_tempo: np.ndarray) -> float:
    """Share of a clip's rows whose best-scoring candidate is within 8 % of the annotated tempo."""
    comb, sound, _, bpm = part
    if not len(comb):
        return float("nan")
    z = np.concatenate([np.ones((len(sound), 1)),
                        np.clip((sound - model["mean"]) / model["scale"], -SOUND_LIMIT, SOUND_LIMIT)], axis=1)
    score = comb + (z @ model["u"])[:, None] * log_tempo + (z @ model["u2"])[:, None] * log_tempo ** 2
    chosen = bpms[score.argmax(axis=1)]
    return float(np.mean(np.abs(np.log(chosen / bpm)) <= np.log1p(RIGHT)))


def to_model(theta: np.ndarray, comb_weight: float, mean: np.ndarray, scale: np.ndarray) -> dict:
    """The fitted weights as the tracker reads them: the prior divided by the comb's weight."""
    n = TempoEstimator.N_SOUND + 1
    return {"u": [round(float(w / comb_weight), 6) for w in theta[1:1 + n]],
            "u2": [round(float(w / comb_weight), 6) for w in theta[1 + n:]],
            "mean": [round(float(m), 6) for m in mean], "scale": [round(float(s), 6) for s in scale]}


def cross_validate(clips: list[tuple[str, Clip]], parts: list[tuple], log_tempo: np.ndarray, l2: float,
                   folds: int) -> dict[str, dict]:
    """The evaluate summary per set (dev, gtzan, valid, train) of every clip tracked with a prior fitted
    on the other folds (the clips of all sets dealt to folds at random, seed 0): unseen recordings of
    kinds that were trained on."""
    fold = np.random.default_rng(0).permutation(len(clips)) % folds
    scored: dict[str, dict] = {}
    for held in range(folds):
        model = to_model(*fit([p for p, f in zip(parts, fold) if f != held], log_tempo, l2))
        make = functools.partial(BeatTracker, tempo_model=model)
        score_fold(clips, fold, held, make, scored)
    return {key: summarise(rows, "ours") for key, rows in scored.items()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=shared_root(), help="shared data root (default ../shared)")
    parser.add_argument("--hold-out", choices=sorted(SETS), help="leave this set out of the training")
    parser.add_argument("--out", type=Path, default=TEMPO_MODEL,
                        help=f"where to write the model (default {TEMPO_MODEL})")
    parser.add_argument("--l2", type=float, default=0.01, help="L2 penalty on the sound's weights")
    parser.add_argument("--cross-validate", type=int, metavar="FOLDS",
                        help="print the beat scores of every clip tracked with a prior fitted on the other "
                             "folds, and write no model")
    args = parser.parse_args(argv)
    keyed = [(key, clip) for keys in SETS.values() for key in keys for clip in set_clips(args.data, key)]
    if not keyed:
        print(f"error: no beat data under {args.data} (set --data or CHOREO_SHARED)", file=sys.stderr)
        return 2
    probe = TempoEstimator(100.0, model=NEUTRAL)
    bpms, log_tempo = probe.bpms, np.log2(probe.bpms / 100.0)
    rows = [clip_rows(clip) for _, clip in keyed]
    if args.cross_validate:
        scores = cross_validate(keyed, rows, log_tempo, args.l2, args.cross_validate)
        for key, m in sorted(scores.items(), key=lambda item: list(SET_NAMES).index(item[0])):
            print(f"{SET_NAMES[key]}: F {m['F']:.3f}, CMLt {m['CMLt']:.3f}, AMLt {m['AMLt']:.3f}, "
                  f"wrong tempo level {m['wrong_level']} of {m['clips']}, lock-on {m['lock_s_median']:.1f} s")
        return 0
    set_of = {key: name for name, keys in SETS.items() for key in keys}
    parts = {name: [p for (key, _), p in zip(keyed, rows) if set_of[key] == name] for name in SETS}
    used = [p for name, group in parts.items() if name != args.hold_out for p in group]
    theta, comb_weight, mean, scale = fit(used, log_tempo, args.l2)
    model = to_model(theta, comb_weight, mean, scale)
    model.update({"inputs": ["1"] + SOUND, "fitted_comb_weight": round(comb_weight, 4), "l2": args.l2,
                  "trained_on": {name: len(group) for name, group in parts.items() if name != args.hold_out},
                  "rows": sum(len(p[0]) for p in used),
                  "command": "python -m realtime.beats.train_tempo"
                  + (f" --hold-out {args.hold_out}" if args.hold_out else "")})
    report = {}
    for name, group in parts.items():
        shares = [level_right(p, model, bpms, log_tempo) for p in group if len(p[0])]
        if shares:
            report[name] = round(float(np.mean(shares)), 3)
    model["rows_at_the_right_level"] = report
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(model, indent=1) + "\n")
    print(f"{model['rows']} rows from {len(used)} clips; rows at the right level {report}; wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
