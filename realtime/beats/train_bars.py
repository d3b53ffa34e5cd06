"""Fit the downbeat model of ``BarTracker`` on the shared annotated sets.

``python -m realtime.beats.train_bars [--data DIR] [--hold-out dev|gtzan|tang] [--out PATH] [--l2 L]
[--cross-validate FOLDS]``

Every clip with annotated downbeats (beats-dev, beats-gtzan, tang2018 train and valid) is streamed through
the live tracker, block by block. At each beat the bar tracker scores, its inputs (the normalised features
of the beat and of its two neighbours) are kept with the beat's annotated place in the bar (the nearest
annotated beat within 70 ms, counted from the downbeat before it, under the clip's meter); a beat with no
annotated beat that near (an off-beat, a beat of a wrong tempo level) has no place. The model is a linear
score, fitted as a conditional logit: for every run of `meter` consecutive placed beats, which of them is
the downbeat — a softmax over the run's scores (L2 on the standardised inputs, L-BFGS). So the score is
learned for what the tracker does with it, pick the heaviest slot, not for an absolute level that
differs from set to set. Written as JSON (default ``realtime/beats/bar_model.json``, which the tracker
loads), the standardisation folded into the weights. ``--hold-out SET`` leaves one set out, so that
``python -m realtime.beats.evaluate --bar-model PATH`` can score it unseen; ``--cross-validate K``
instead deals the clips with downbeats of all sets to K folds and prints the bar scores of every clip
tracked with a model fitted on the other folds (and writes no model). The beat grid does not depend on
the model, so one pass gives the training rows.
"""

from __future__ import annotations

import argparse
import functools
import json
import sys
from pathlib import Path

import numpy as np
from scipy.optimize import minimize

from realtime.beats.evaluate import SET_NAMES, Clip, blocks, reference_meter, score_fold, set_clips, shared_root, summarise
from realtime.beats.tracker import BAR_MODEL, RHYTHM_STEPS, BarTracker, BeatTracker

FEATURES = ([f"flux {i}" for i in range(4)] + [f"spectral change {i}" for i in range(4)]
            + ["chroma change 1", "chroma change 2", "bass energy change"]
            + [f"rhythm step {step} flux {i}" for step in range(RHYTHM_STEPS) for i in range(4)])
SETS = {"dev": ("dev",), "gtzan": ("gtzan",), "tang": ("valid", "train")}
TOLERANCE_S = 0.07


class RecordingBars(BarTracker):
    """The bar tracker, keeping the inputs and the time (sample) of every beat it scores."""

    def reset(self) -> None:
        super().reset()
        self.rows: list[tuple[int, np.ndarray]] = []

    def _score(self, beat: int, logit: float) -> None:
        self.rows.append((self.scored_at, self.context))
        super()._score(beat, logit)


def places(times: np.ndarray, beats: np.ndarray, downbeats: np.ndarray) -> tuple[np.ndarray, int]:
    """(the annotated place in the bar, 1..meter, of the beat nearest each time within 70 ms, else 0;
    the clip's meter). Beats before the first downbeat count back from it."""
    meter = reference_meter(beats, downbeats)
    bar_start = np.searchsorted(downbeats, beats + 1e-3) - 1  # the downbeat at or before each beat
    after = np.searchsorted(beats, downbeats - 1e-3)  # each downbeat's beat index
    index = np.arange(beats.size)
    place = np.where(bar_start >= 0, index - after[np.maximum(bar_start, 0)],
                     (index - after[0]) % max(meter, 1)) + 1
    nearest = np.argmin(np.abs(times[:, None] - beats[None, :]), axis=1)
    near = np.abs(beats[nearest] - times) <= TOLERANCE_S
    found = np.where(near & (place[nearest] >= 1) & (place[nearest] <= meter), place[nearest], 0)
    return (found if meter in BarTracker.METERS else np.zeros_like(found)), meter


def training_rows(clip: Clip) -> tuple[np.ndarray, np.ndarray, int]:
    """(inputs [n, 129], place in the bar [n] (0: none), meter) of one clip's scored beats, in order."""
    zero = {"weights": [0.0] * BarTracker.N_FEATURES * BarTracker.CONTEXT, "bias": 0.0}
    tracker: BeatTracker | None = None
    rows: list[tuple[int, np.ndarray]] = []
    rate = 0
    for samples, start, rate in blocks(clip.audio):
        if tracker is None:
            tracker = BeatTracker(rate, bar_model=zero)  # (the shipped model may be the one being rebuilt)
            tracker.bars = RecordingBars(zero)
        tracker.process(samples, start)
        rows.extend(tracker.bars.rows)  # (the bar tracker is reset on a fresh lock: collect as we go)
        tracker.bars.rows.clear()
    if not rows:
        return np.zeros((0, BarTracker.N_FEATURES * BarTracker.CONTEXT)), np.zeros(0, int), 0
    times = np.asarray([at for at, _ in rows]) / rate
    place, meter = places(times, np.loadtxt(clip.beats, ndmin=1), np.loadtxt(clip.downbeats, ndmin=1))
    return np.stack([inputs for _, inputs in rows]), place, meter


def bar_runs(inputs: np.ndarray, place: np.ndarray, meter: int) -> tuple[np.ndarray, np.ndarray]:
    """(rows [runs, meter, d], which of each run is the downbeat): every `meter` consecutive placed beats
    that hold one downbeat."""
    runs, targets = [], []
    for first in range(place.size - meter + 1):
        run = place[first:first + meter]
        if run.all() and np.count_nonzero(run == 1) == 1:
            runs.append(inputs[first:first + meter])
            targets.append(int(np.flatnonzero(run == 1)[0]))
    return np.asarray(runs).reshape(-1, meter, inputs.shape[1]), np.asarray(targets, int)


def fit_bars(clips: list[tuple[np.ndarray, np.ndarray, int]], l2: float) -> tuple[np.ndarray, float]:
    """Weights and bias of the conditional logit (the bias only undoes the standardisation)."""
    inputs = np.concatenate([rows for rows, _, _ in clips])
    mean, scale = inputs.mean(axis=0), inputs.std(axis=0) + 1e-9
    by_meter: dict[int, list[tuple[np.ndarray, np.ndarray]]] = {}
    for rows, place, meter in clips:
        if meter in BarTracker.METERS:
            by_meter.setdefault(meter, []).append(bar_runs((rows - mean) / scale, place, meter))
    runs = [(np.concatenate([r for r, _ in parts]), np.concatenate([t for _, t in parts]))
            for parts in by_meter.values()]

    def loss(w: np.ndarray) -> tuple[float, np.ndarray]:
        value, gradient = 0.5 * l2 * float(w @ w), l2 * w
        for rows, target in runs:
            logits = rows @ w
            logits -= logits.max(axis=1, keepdims=True)
            p = np.exp(logits)
            p /= p.sum(axis=1, keepdims=True)
            picked = np.arange(target.size)
            value -= float(np.log(p[picked, target] + 1e-12).sum())
            p[picked, target] -= 1.0
            gradient = gradient + np.einsum("rm,rmd->d", p, rows)
        return value, gradient

    w = minimize(loss, np.zeros(inputs.shape[1]), jac=True, method="L-BFGS-B", options={"maxiter": 1000}).x
    return w / scale, float(-(mean / scale) @ w)


def to_model(weights: np.ndarray, bias: float) -> dict:
    return {"weights": [round(float(w), 6) for w in weights], "bias": round(bias, 6)}


def cross_validate(clips: list[tuple[str, Clip]], parts: list[tuple[np.ndarray, np.ndarray, int]], l2: float,
                   folds: int) -> dict[str, dict]:
    """The evaluate summary per set (dev, gtzan, valid, train) of every clip tracked with a bar model fitted
    on the other folds (the clips dealt to folds at random, seed 0): unseen recordings of kinds that were
    trained on."""
    fold = np.random.default_rng(0).permutation(len(clips)) % folds
    scored: dict[str, dict] = {}
    for held in range(folds):
        model = to_model(*fit_bars([p for p, f in zip(parts, fold) if f != held], l2))
        score_fold(clips, fold, held, functools.partial(BeatTracker, bar_model=model), scored)
    return {key: summarise(rows, "ours") for key, rows in scored.items()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=shared_root(), help="shared data root (default ../shared)")
    parser.add_argument("--hold-out", choices=sorted(SETS), help="leave this set out of the training")
    parser.add_argument("--out", type=Path, default=BAR_MODEL, help=f"where to write the model (default {BAR_MODEL})")
    parser.add_argument("--l2", type=float, default=3.0, help="L2 penalty on the standardised weights (default 3)")
    parser.add_argument("--cross-validate", type=int, metavar="FOLDS",
                        help="print the bar scores of every clip tracked with a model fitted on the other folds, "
                             "and write no model")
    args = parser.parse_args(argv)
    if args.cross_validate:
        keyed = [(key, clip) for keys in SETS.values() for key in keys for clip in set_clips(args.data, key)
                 if clip.downbeats]
        if not keyed:
            print(f"error: no annotated downbeats under {args.data} (set --data or CHOREO_SHARED)", file=sys.stderr)
            return 2
        scores = cross_validate(keyed, [training_rows(clip) for _, clip in keyed], args.l2, args.cross_validate)
        for key, m in sorted(scores.items(), key=lambda item: list(SET_NAMES).index(item[0])):
            print(f"{SET_NAMES[key]}: downbeat F {m['downbeat_F']:.3f}, meter right on {m['meter_right']} of "
                  f"{m['bar_clips']} (beat F {m['F']:.3f})")
        return 0
    used = {name: keys for name, keys in SETS.items() if name != args.hold_out}
    clips = {name: [c for key in keys for c in set_clips(args.data, key) if c.downbeats] for name, keys in used.items()}
    if not any(clips.values()):
        print(f"error: no annotated downbeats under {args.data} (set --data or CHOREO_SHARED)", file=sys.stderr)
        return 2
    parts = [training_rows(clip) for group in clips.values() for clip in group]
    weights, bias = fit_bars(parts, args.l2)
    # how often the heaviest beat of a run is its downbeat, on the training runs
    picks = [bar_runs(rows, place, meter) for rows, place, meter in parts if meter in BarTracker.METERS]
    hits = sum(int(np.sum(np.argmax(r @ weights, axis=1) == t)) for r, t in picks if t.size)
    total = sum(t.size for _, t in picks)
    if not total:
        print("error: no bar of placed beats to learn from (are the beats tracked at all?)", file=sys.stderr)
        return 2
    model = to_model(weights, bias)
    model.update({"inputs": [f"{where}: {name}" for where in ("beat before", "beat", "beat after") for name in FEATURES],
                  "trained_on": {name: len(group) for name, group in clips.items()}, "runs": total,
                  "train_run_accuracy": round(hits / total, 4), "l2": args.l2,
                  "command": "python -m realtime.beats.train_bars" + (f" --hold-out {args.hold_out}" if args.hold_out else "")})
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(model, indent=1) + "\n")
    print(f"{total} bars of beats from {len(parts)} clips; the downbeat is the heaviest beat of "
          f"{hits / total:.1%} of them; wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
