"""Train the CDHC dancer: `python -m models.train --out runs/cdhc [--data DIR --epochs N --seed S]`.

Teacher forcing with two guards against rollout collapse: Gaussian noise on the fed-back poses and a
second pass that feeds the model's own (detached) predictions back with a probability that ramps up
over training (scheduled sampling). Checkpoints are written every epoch and resumed with --resume.
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from models.cdhc import CDHCConfig, CDHCDancer, anchor_valid_mask
from models.data import (STYLES, DataMissing, Dance, data_hash, fit_skeleton, git_revision,
                         load_dances, normalisation, resolve_data_dir, style_vector)
from models.lstm_mdn import LSTMMDNConfig, LSTMMDNDancer

ARCHS = {"cdhc": (CDHCConfig, CDHCDancer), "lstm_mdn": (LSTMMDNConfig, LSTMMDNDancer)}


def dance_arrays(dance: Dance) -> dict[str, np.ndarray]:
    """Model inputs/targets of a whole dance; prev_pose[t] = pose[t-1] (pose[0] at t = 0)."""
    prev = np.concatenate([dance.features[:1], dance.features[:-1]])
    style = np.repeat(style_vector(dance.style)[None], dance.frames, 0)
    return {"prev": prev, "target": dance.features, "mel": dance.mel, "beat": dance.beat,
            "style": style, "fired": dance.fired, "anchor_target": dance.features[dance.next_beat]}


class WindowSampler:
    """Random fixed-length windows, dances weighted by length."""

    def __init__(self, dances: list[Dance], window: int, rng: np.random.Generator) -> None:
        self.arrays = [dance_arrays(d) for d in dances]
        lengths = np.array([d.frames for d in dances], float)
        self.window = min(window, int(lengths.min()))
        self.weights = lengths / lengths.sum()
        self.rng = rng

    def batch(self, size: int) -> dict[str, torch.Tensor]:
        picks = self.rng.choice(len(self.arrays), size=size, p=self.weights)
        out: dict[str, list] = {}
        for i in picks:
            arrays = self.arrays[i]
            start = self.rng.integers(0, len(arrays["target"]) - self.window + 1)
            for key, value in arrays.items():
                out.setdefault(key, []).append(value[start:start + self.window])
        return {k: torch.from_numpy(np.stack(v)) for k, v in out.items()}


def noisy(model, prev: torch.Tensor, sigma: float) -> torch.Tensor:
    if sigma <= 0:
        return prev
    return model.denormalise(model.normalise(prev) + sigma * torch.randn_like(prev))


def run_batch(model, batch: dict, args, ss_prob: float, train: bool) -> dict:
    fired = batch["fired"]
    valid = anchor_valid_mask(fired)
    target_anchor = model.normalise(batch["anchor_target"])
    b = fired.shape[0]
    if train:
        valid = valid * (torch.rand(b, 1) >= args.anchor_dropout).float()
        gt_mix = (torch.rand(b, 1, 1) < args.anchor_teacher).float()
        anchor_gt = target_anchor + args.anchor_noise * torch.randn_like(target_anchor)
    prev = noisy(model, batch["prev"], args.noise if train else 0.0)

    def forward(prev_pose):
        if not train:
            return model(prev_pose, batch["mel"], batch["beat"], batch["style"], fired, valid)
        # a noisy true next-beat pose, or the latched generator output (detached)
        return model(prev_pose, batch["mel"], batch["beat"], batch["style"], fired, valid,
                     teacher_anchor=anchor_gt, teacher_mix=gt_mix)

    pred, generated = forward(prev)
    loss, parts = model.training_loss(pred, batch["target"])
    if train and ss_prob > 0:
        with torch.no_grad():
            own = model.feedback(pred.detach())
        fed = torch.cat([prev[:, :1], own[:, :-1]], 1)
        mask = (torch.rand(fed.shape[:2] + (1,)) < ss_prob).float()
        pred2, _ = forward(mask * noisy(model, fed, args.noise) + (1 - mask) * prev)
        loss = 0.5 * (loss + model.training_loss(pred2, batch["target"])[0])
    parts["pose_loss"] = loss
    beat_rows = fired > 0.5  # the generator is used only on beat frames; train it on every frame
    parts["anchor"] = (generated - target_anchor).abs().mean()
    parts["anchor_beats"] = (generated - target_anchor).abs()[beat_rows].mean() if beat_rows.any() \
        else parts["anchor"]
    parts["loss"] = loss + parts["anchor"]
    return parts


def build_model(args, train_dances, skeleton):
    model_type = ARCHS[args.arch][1]
    if args.arch == "cdhc":
        config = CDHCConfig(channels=args.channels)
    else:
        config = LSTMMDNConfig(hidden=args.hidden, layers=args.layers, mixtures=args.mixtures)
    pose_mean, pose_std, mel_mean, mel_std = normalisation(train_dances)
    return model_type(config, pose_mean, pose_std, mel_mean, mel_std,
                      np.asarray(skeleton.lengths, np.float32), skeleton.ancestry())


def seed_poses(dances: list[Dance], per_style: int, rng: np.random.Generator) -> dict:
    """A few real starting poses per style (the generator's seed picks one)."""
    out = {}
    for style in STYLES:
        pool = [d for d in dances if d.style == style]
        if not pool:
            continue
        picks = []
        for _ in range(per_style):
            dance = pool[rng.integers(len(pool))]
            picks.append(dance.features[rng.integers(dance.frames)].tolist())
        out[style] = picks
    return out


def evaluate_loss(model, dances, args) -> float:
    model.eval()
    with torch.no_grad():
        total, frames = 0.0, 0
        for dance in dances:
            arrays = {k: torch.from_numpy(v[None]) for k, v in dance_arrays(dance).items()}
            parts = run_batch(model, arrays, args, 0.0, train=False)
            total += float(parts["pose_loss"]) * dance.frames
            frames += dance.frames
    model.train()
    return total / frames


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--arch", default="cdhc", choices=sorted(ARCHS))
    p.add_argument("--data", default=None, help="Tang 2018 folder (default ../shared/data/tang2018 "
                   "or $CHOREO_TANG2018)")
    p.add_argument("--out", default="runs/cdhc", help="run folder (checkpoint + metadata)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--epochs", type=int, default=30)
    p.add_argument("--steps-per-epoch", type=int, default=0, help="0 = one pass over the frames")
    p.add_argument("--channels", type=int, default=64, help="cdhc: conv channels")
    p.add_argument("--hidden", type=int, default=192, help="lstm_mdn: LSTM width")
    p.add_argument("--layers", type=int, default=3, help="lstm_mdn: LSTM layers")
    p.add_argument("--mixtures", type=int, default=24, help="lstm_mdn: Gaussians in the MDN")
    p.add_argument("--styles", default=None,
                   help="comma-separated styles to train on (per-style weights); default all")
    p.add_argument("--window", type=int, default=200)
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--noise", type=float, default=0.15, help="std of fed-back pose noise (z units)")
    p.add_argument("--ss-max", type=float, default=0.5, help="final scheduled-sampling probability")
    p.add_argument("--anchor-dropout", type=float, default=0.2)
    p.add_argument("--anchor-teacher", type=float, default=0.5,
                   help="fraction of windows conditioned on the true next-beat pose")
    p.add_argument("--anchor-noise", type=float, default=0.3)
    p.add_argument("--ids", default=None, help="comma-separated dance ids instead of the train split")
    p.add_argument("--valid-ids", default=None)
    p.add_argument("--max-seconds", type=float, default=None, help="cut each dance (tiny runs)")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--time-limit", type=float, default=0.0,
                   help="minutes; the LR and sampling schedules then run on elapsed time")
    p.add_argument("--resume", action="store_true")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    command = "python -m models.train " + " ".join(shlex.quote(a) for a in
                                                     (sys.argv[1:] if argv is None else argv))
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    try:
        root = resolve_data_dir(args.data)
        ids = args.ids.split(",") if args.ids else None
        train = load_dances(root, "train", ids=ids, max_seconds=args.max_seconds)
        valid_ids = args.valid_ids.split(",") if args.valid_ids else None
        valid = load_dances(root, "valid", ids=valid_ids, max_seconds=args.max_seconds)
        if args.styles:
            wanted = args.styles.split(",")
            unknown = sorted(set(wanted) - set(STYLES))
            if unknown:
                raise DataMissing(f"unknown style {unknown[0]!r}; known: {', '.join(STYLES)}")
            train = [d for d in train if d.style in wanted]
            valid = [d for d in valid if d.style in wanted] or valid
            if not train:
                raise DataMissing(f"no training dances of style {args.styles}")
    except DataMissing as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    skeleton = fit_skeleton(root, train)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    checkpoint_path = out / "checkpoint.pt"
    model = build_model(args, train, skeleton)
    optimiser = torch.optim.Adam(model.parameters(), lr=args.lr)
    sampler = WindowSampler(train, args.window, rng)
    frames = sum(d.frames for d in train)
    steps = args.steps_per_epoch or max(1, math.ceil(frames / (sampler.window * args.batch)))
    total_steps = steps * args.epochs
    start_epoch, history, best, elapsed, earlier = 0, [], math.inf, 0.0, []
    if args.resume and checkpoint_path.exists():
        state = torch.load(checkpoint_path, weights_only=False)
        model.load_state_dict(state["model"])
        optimiser.load_state_dict(state["optimiser"])
        start_epoch, history, best = state["epoch"], state["history"], state["best"]
        elapsed = state["elapsed_s"]
        earlier = state["meta"].get("commands", [state["meta"]["command"]])
        rng.bit_generator.state = state["rng"]
        torch.set_rng_state(state["torch_rng"])
        print(f"resumed at epoch {start_epoch}")
    meta = {"arch": args.arch, "config": model.config.to_dict(), "skeleton": skeleton.to_dict(),
            "styles": list(STYLES), "fps": 25, "data_hash": data_hash(root), "command": command,
            "commands": earlier + [command],
            "git_revision": git_revision(), "train_ids": [d.id for d in train],
            "valid_ids": [d.id for d in valid], "train_frames": frames, "args": vars(args),
            "seed_poses": seed_poses(train, 4, np.random.default_rng(args.seed)),
            "receptive_field_frames": model.receptive_field(),
            "trained_styles": sorted({d.style for d in train}),
            "parameters": sum(p.numel() for p in model.parameters())}
    model.train()
    limit_s = args.time_limit * 60.0
    progress = lambda step, seconds: max(step / total_steps, seconds / limit_s if limit_s else 0.0)
    epoch = start_epoch
    while epoch < args.epochs and progress(epoch * steps, elapsed) < 1.0:
        began = time.time()
        ss_prob = args.ss_max * min(1.0, progress(epoch * steps, elapsed) / 0.6)
        sums: dict[str, float] = {}
        bar = tqdm(range(steps), desc=f"epoch {epoch + 1}", leave=False,
                   mininterval=5.0)
        for i in bar:
            done = progress(epoch * steps + i, elapsed + time.time() - began)
            # warm-up over the first 5 % of the budget (steps or time, whichever ends first), then
            # cosine to 5 %; the budget, not --epochs, sets the pace when --time-limit is given
            warm = min(1.0, max(done, 1.0 / max(1, total_steps)) / 0.05)
            for group in optimiser.param_groups:
                group["lr"] = args.lr * warm * (0.05 + 0.475 * (1 + math.cos(math.pi * min(1.0, done))))
            parts = run_batch(model, sampler.batch(args.batch), args, ss_prob, train=True)
            optimiser.zero_grad()
            parts["loss"].backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            optimiser.step()
            for key, value in parts.items():
                sums[key] = sums.get(key, 0.0) + float(value.detach()) / steps
            bar.set_postfix(loss=f"{float(parts['loss'].detach()):.3f}")
        epoch += 1
        valid_loss = evaluate_loss(model, valid, args)
        elapsed += time.time() - began
        record = {"epoch": epoch, "valid_loss": valid_loss, "ss_prob": ss_prob,
                  "elapsed_s": round(elapsed, 1), **{k: round(v, 5) for k, v in sums.items()}}
        history.append(record)
        print(json.dumps(record), flush=True)
        if valid_loss < best:
            best = valid_loss
            torch.save({"model": model.state_dict(), "meta": meta, "epoch": epoch},
                       out / "best.pt")
        torch.save({"model": model.state_dict(), "optimiser": optimiser.state_dict(),
                    "epoch": epoch, "history": history,
                    "best": best, "elapsed_s": elapsed, "meta": meta, "rng": rng.bit_generator.state,
                    "torch_rng": torch.get_rng_state()}, checkpoint_path)
    meta.update({"history": history, "train_time_s": round(elapsed, 1), "best_valid_loss": best,
                 "epochs_done": epoch})
    (out / "train_meta.json").write_text(json.dumps(meta, indent=1))
    print(f"done: {epoch} epochs in {elapsed / 60:.1f} min, best valid loss {best:.4f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
