"""Fit the downbeat model of ``BarTracker`` on the shared annotated sets.

``python -m realtime.beats.train_bars [--data DIR] [--hold-out dev|gtzan|tang] [--out PATH]``

Every clip with annotated downbeats (beats-dev, beats-gtzan, tang2018 train and valid) is streamed through
the live tracker, block by block. At each beat the bar tracker scores, its inputs (the normalised features
of the beat and of its two neighbours) are kept with a label: is this beat within 70 ms of an annotated
downbeat. Only the beats within 70 ms of an annotated beat are kept (an off-beat or a beat of a wrong
tempo level is no example of either). An L2-regularised logistic regression over all of them (Newton steps, numpy) is the model,
written as JSON (default ``realtime/beats/bar_model.json``, which the tracker loads). ``--hold-out SET``
leaves one set out, so that ``python -m realtime.beats.evaluate --bar-model PATH`` can score it unseen.
The beat grid does not depend on the model, so one pass gives the training rows.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from realtime.beats.evaluate import Clip, blocks, set_clips, shared_root
from realtime.beats.tracker import BAR_MODEL, BarTracker, BeatTracker

FEATURES = ([f"flux {i}" for i in range(4)] + [f"spectral change {i}" for i in range(4)]
            + ["chroma change 1", "chroma change 2", "bass energy change"])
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


def training_rows(clip: Clip) -> tuple[np.ndarray, np.ndarray]:
    """(inputs [n, 33], labels [n]) of one clip's scored beats."""
    zero = {"weights": [0.0] * BarTracker.N_FEATURES * BarTracker.CONTEXT, "bias": 0.0}
    tracker: BeatTracker | None = None
    rows: list[tuple[int, np.ndarray]] = []
    rate = 0
    for samples, start, rate in blocks(clip.audio):
        if tracker is None:
            tracker = BeatTracker(rate)
            tracker.bars = RecordingBars(zero)
        tracker.process(samples, start)
        rows.extend(tracker.bars.rows)  # (the bar tracker is reset on a fresh lock: collect as we go)
        tracker.bars.rows.clear()
    downbeats = np.loadtxt(clip.downbeats, ndmin=1)
    beats = np.loadtxt(clip.beats, ndmin=1)
    if not rows:
        return np.zeros((0, BarTracker.N_FEATURES * BarTracker.CONTEXT)), np.zeros(0)
    times = np.asarray([at for at, _ in rows]) / rate
    # only the beats the tracker got right teach the bar: an off-beat is neither beat 1 nor another beat
    on_beat = np.min(np.abs(times[:, None] - beats[None, :]), axis=1) <= TOLERANCE_S
    labels = np.min(np.abs(times[:, None] - downbeats[None, :]), axis=1) <= TOLERANCE_S
    inputs = np.stack([inputs for _, inputs in rows])
    return inputs[on_beat], labels[on_beat].astype(np.float64)


def fit_logistic(inputs: np.ndarray, labels: np.ndarray, l2: float = 1.0, steps: int = 30) -> tuple[np.ndarray, float]:
    """Weights and bias of an L2 logistic regression (Newton's method; the bias is not penalised)."""
    design = np.concatenate([inputs, np.ones((inputs.shape[0], 1))], axis=1)
    penalty = l2 * np.eye(design.shape[1])
    penalty[-1, -1] = 0.0
    w = np.zeros(design.shape[1])
    for _ in range(steps):
        p = 1.0 / (1.0 + np.exp(-design @ w))
        gradient = design.T @ (p - labels) + penalty @ w
        hessian = (design * (p * (1.0 - p))[:, None]).T @ design + penalty
        step = np.linalg.solve(hessian, gradient)
        w -= step
        if np.abs(step).max() < 1e-8:
            break
    return w[:-1], float(w[-1])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=shared_root(), help="shared data root (default ../shared)")
    parser.add_argument("--hold-out", choices=sorted(SETS), help="leave this set out of the training")
    parser.add_argument("--out", type=Path, default=BAR_MODEL, help=f"where to write the model (default {BAR_MODEL})")
    args = parser.parse_args(argv)
    used = {name: keys for name, keys in SETS.items() if name != args.hold_out}
    clips = {name: [c for key in keys for c in set_clips(args.data, key) if c.downbeats] for name, keys in used.items()}
    if not any(clips.values()):
        print(f"error: no annotated downbeats under {args.data} (set --data or CHOREO_SHARED)", file=sys.stderr)
        return 2
    parts = [training_rows(clip) for group in clips.values() for clip in group]
    inputs = np.concatenate([p[0] for p in parts])
    labels = np.concatenate([p[1] for p in parts])
    weights, bias = fit_logistic(inputs, labels)
    accuracy = float(np.mean(((inputs @ weights + bias) > 0.0) == (labels > 0.5)))
    model = {"weights": [round(float(w), 6) for w in weights], "bias": round(bias, 6),
             "inputs": [f"{where}: {name}" for where in ("beat before", "beat", "beat after") for name in FEATURES],
             "trained_on": {name: len(group) for name, group in clips.items()}, "beats": int(labels.size),
             "downbeat_share": round(float(labels.mean()), 4), "train_accuracy": round(accuracy, 4),
             "command": "python -m realtime.beats.train_bars" + (f" --hold-out {args.hold_out}" if args.hold_out else "")}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(model, indent=1) + "\n")
    print(f"{labels.size} beats from {len(parts)} clips, {labels.mean():.1%} downbeats; "
          f"training accuracy {accuracy:.3f}; wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
