"""Fit the learned beat activation of ``OnsetActivation`` on the shared annotated sets (PyTorch, CPU).

``python -m realtime.beats.train_onsets [--data DIR] [--hold-out dev|gtzan|tang] [--out PATH] [--steps N]
[--cross-validate FOLDS]``

Every clip of beats-dev, beats-gtzan and tang2018 train + valid is streamed through the tracker's
``OnsetEnvelope``, block by block as live; each hop's inputs are the log-mel rise and the mean-removed
log-mel (24 bands each). A hop is a positive example when an annotated beat lies within one hop of it.
The network is a causal 1-D convolution over the last ``CONTEXT`` hops (ReLU hidden layer) and one
logistic output, fitted by Adam on random 12 s crops (each clip drawn equally often) with a binary
cross-entropy; the weights are written as JSON (default ``realtime/beats/onset_model.json``), with the
inputs' standardisation, and run in numpy by the tracker. ``--hold-out SET`` leaves one set out, so that
``python -m realtime.beats.evaluate --onset-model PATH`` scores it unseen.

The activation weighs the onset envelope that the beat phase is read from (the PLL's comb); the
tempo's autocorrelation reads the plain envelope, so the tempo prior does not depend on it.
``--cross-validate K`` deals the clips of all sets to K folds (seed 0, the folds of ``train_tempo
--cross-validate K``) and, per fold, fits the activation and the tempo prior (``train_tempo``'s fit)
without the fold and tracks the fold's clips with both: the evaluate scores of every clip tracked by
models that never heard it. It writes no model.
"""

from __future__ import annotations

import argparse
import functools
import json
import sys
from pathlib import Path

import numpy as np

from realtime.beats.evaluate import SET_NAMES, Clip, blocks, score_fold, set_clips, shared_root, summarise
from realtime.beats.tracker import (BAND_GROUPS, ONSET_MODEL, BeatTracker, OnsetActivation, OnsetEnvelope,
                                    TempoEstimator, default_hop)

SETS = ("dev", "gtzan", "valid", "train")
HOLD_OUT = {"dev": ("dev",), "gtzan": ("gtzan",), "tang": ("valid", "train")}  # as train_tempo's
CONTEXT = 8  # hops the activation reads (93 ms)
HIDDEN = 24
CROP = 1024  # hops per training crop (12 s)
BATCH = 32
TOLERANCE = 1  # hops either side of an annotated beat that count as a beat


def clip_inputs(clip: Clip) -> tuple[np.ndarray, np.ndarray]:
    """(inputs [hops, 48] before standardisation, beat labels [hops]) of one clip, as the tracker hears it."""
    envelope: OnsetEnvelope | None = None
    rows: list[np.ndarray] = []
    pending = np.zeros(0, np.float32)
    hop = 1
    rate = 1
    for samples, _, rate in blocks(clip.audio):
        if envelope is None:
            hop = default_hop(rate)
            envelope = OnsetEnvelope(rate, hop)
        pending = np.concatenate([pending, samples])
        count = pending.size // hop
        for first in range(0, count, OnsetEnvelope.BATCH):
            n = min(OnsetEnvelope.BATCH, count - first)
            envelope.process(pending[first * hop:(first + n) * hop].reshape(n, hop))
            rows.append(envelope.features.copy())
        pending = pending[count * hop:]
    inputs = activation_inputs(np.concatenate(rows))
    labels = np.zeros(len(inputs), np.float32)
    frames = np.rint(np.loadtxt(clip.beats, ndmin=1) * rate / hop).astype(int)
    for shift in range(-TOLERANCE, TOLERANCE + 1):
        at = frames + shift
        labels[at[(at >= 0) & (at < labels.size)]] = 1.0
    return inputs.astype(np.float32), labels


def activation_inputs(features: np.ndarray) -> np.ndarray:
    """[hops, 48] of a stream's ``OnsetEnvelope.features`` [hops, 40]: what ``OnsetActivation`` reads of
    each hop before standardising (the log-mel rise, from silence before the first hop, and the
    mean-removed log-mel)."""
    groups, bands = len(BAND_GROUPS), OnsetActivation.N_INPUTS // 2
    mel = features[:, groups:groups + bands]
    rise = np.maximum(np.diff(mel, axis=0, prepend=0.0), 0.0)
    return np.concatenate([rise, mel - mel.mean(axis=1, keepdims=True)], axis=1)


def fit(parts: list[tuple[np.ndarray, np.ndarray]], steps: int, seed: int = 0) -> dict:
    """The activation's weights (the JSON the tracker loads) fitted on (inputs, labels) of some clips."""
    import torch

    torch.manual_seed(seed)
    torch.set_num_threads(1)
    rng = np.random.default_rng(seed)
    stacked = np.concatenate([p[0] for p in parts])
    mean, scale = stacked.mean(axis=0), stacked.std(axis=0) + 1e-6
    clips = [((x - mean) / scale, y) for x, y in parts if len(x) > CROP]
    positive = float(np.mean(np.concatenate([y for _, y in clips])))
    net = network()
    optimiser = torch.optim.Adam(net.parameters(), lr=3e-3, weight_decay=1e-5)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimiser, steps)
    loss_of = torch.nn.BCEWithLogitsLoss(pos_weight=torch.tensor((1.0 - positive) / positive))
    for _ in range(steps):
        xs, ys = [], []
        for index in rng.integers(len(clips), size=BATCH):
            x, y = clips[index]
            at = int(rng.integers(len(x) - CROP))
            xs.append(x[at:at + CROP])
            ys.append(y[at:at + CROP])
        x = torch.from_numpy(np.stack(xs)).transpose(1, 2)
        y = torch.from_numpy(np.stack(ys))
        loss = loss_of(net(x)[:, 0, CONTEXT:], y[:, CONTEXT:])
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        schedule.step()
    return {**weights(net, mean, scale), "final_loss": round(float(loss.detach()), 4)}


def network() -> "torch.nn.Sequential":
    """The activation as a torch network over [batch, inputs, hops] (standardised): a causal convolution
    over ``CONTEXT`` hops (zeros before the first), ReLU, one logit per hop."""
    import torch

    return torch.nn.Sequential(torch.nn.ConstantPad1d((CONTEXT - 1, 0), 0.0),
                               torch.nn.Conv1d(OnsetActivation.N_INPUTS, HIDDEN, CONTEXT), torch.nn.ReLU(),
                               torch.nn.Conv1d(HIDDEN, 1, 1))


def weights(net: "torch.nn.Sequential", mean: np.ndarray, scale: np.ndarray) -> dict:
    """The network's weights as ``OnsetActivation`` reads them."""
    conv, out = net[1], net[3]
    # conv weight [hidden, inputs, context] -> w1 [context * inputs, hidden], oldest hop first
    w1 = conv.weight.detach().numpy().transpose(2, 1, 0).reshape(-1, conv.out_channels)
    return {"context": conv.kernel_size[0], "mean": mean.round(6).tolist(), "scale": scale.round(6).tolist(),
            "w1": w1.round(6).tolist(), "b1": conv.bias.detach().numpy().round(6).tolist(),
            "w2": out.weight.detach().numpy().reshape(-1).round(6).tolist(),
            "b2": round(float(out.bias.detach().numpy()[0]), 6)}


def cross_validate(keyed: list[tuple[str, Clip]], parts: list[tuple], folds: int, steps: int) -> dict[str, dict]:
    """The evaluate summary per set of every clip tracked with an activation and a tempo prior fitted on
    the other folds."""
    from realtime.beats import train_tempo

    probe = TempoEstimator(100.0, model=train_tempo.NEUTRAL)
    log_tempo = np.log2(probe.bpms / 100.0)
    fold = np.random.default_rng(0).permutation(len(keyed)) % folds
    rows = [train_tempo.clip_rows(clip) for _, clip in keyed]  # the tempo stage does not read the activation
    scored: dict[str, dict] = {}
    for held in range(folds):
        onset = fit([p for p, f in zip(parts, fold) if f != held], steps)
        tempo = train_tempo.to_model(*train_tempo.fit([r for r, f in zip(rows, fold) if f != held], log_tempo, 0.01))
        make = functools.partial(BeatTracker, tempo_model=tempo, onset_model=onset)
        score_fold(keyed, fold, held, make, scored)
        print(f"fold {held + 1} of {folds} done", file=sys.stderr, flush=True)
    return {key: summarise(rows, "ours") for key, rows in scored.items()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=shared_root(), help="shared data root (default ../shared)")
    parser.add_argument("--hold-out", choices=sorted(HOLD_OUT), help="leave this set out of the training")
    parser.add_argument("--out", type=Path, default=ONSET_MODEL, help=f"where to write the model (default {ONSET_MODEL})")
    parser.add_argument("--steps", type=int, default=1500, help="Adam steps")
    parser.add_argument("--cross-validate", type=int, metavar="FOLDS",
                        help="print the beat scores of every clip tracked with models fitted on the other folds, "
                             "and write no model")
    args = parser.parse_args(argv)
    keyed = [(key, clip) for key in SETS for clip in set_clips(args.data, key)]
    if not keyed:
        print(f"error: no beat data under {args.data} (set --data or CHOREO_SHARED)", file=sys.stderr)
        return 2
    parts = [clip_inputs(clip) for _, clip in keyed]
    if args.cross_validate:
        scores = cross_validate(keyed, parts, args.cross_validate, args.steps)
        for key, m in sorted(scores.items(), key=lambda item: SETS.index(item[0])):
            print(f"{SET_NAMES[key]}: F {m['F']:.3f}, CMLt {m['CMLt']:.3f}, AMLt {m['AMLt']:.3f}, "
                  f"wrong tempo level {m['wrong_level']} of {m['clips']}, lock-on {m['lock_s_median']:.1f} s")
        return 0
    left_out = HOLD_OUT.get(args.hold_out, ())
    used = [p for (key, _), p in zip(keyed, parts) if key not in left_out]
    if not used:
        print(f"error: no clips left to train on without {args.hold_out}", file=sys.stderr)
        return 2
    model = fit(used, args.steps)
    model.update({"inputs": "per hop: log-mel rise (24 bands), mean-removed log-mel (24 bands)",
                  "trained_on": {SET_NAMES[key]: sum(k == key for k, _ in keyed) for key in SETS
                                 if key not in left_out},
                  "hops": int(sum(len(p[1]) for p in used)), "steps": args.steps,
                  "command": "python -m realtime.beats.train_onsets"
                  + (f" --hold-out {args.hold_out}" if args.hold_out else "")})
    args.out.write_text(json.dumps(model) + "\n")
    print(f"{model['hops']} hops from {len(used)} clips, final loss {model['final_loss']}; wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
