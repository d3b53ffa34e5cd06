"""Export a trained dancer as a streaming ONNX step graph + metadata JSON.

`python -m models.export --run runs/cdhc --out models/cdhc.onnx` writes models/cdhc.onnx (one frame
per call; every dilated layer's past frames and the latched anchor are explicit inputs/outputs) and
models/cdhc.json (skeleton, link lengths, fps, mel parameters, styles, I/O names, provenance).
models/checkpoints/cdhc.pt keeps the torch weights for the parity test (outside the package data).
`--window` also writes the whole-window graph the benchmark recomputes each frame for comparison.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path

import numpy as np
import torch
from torch import nn

from models.data import DataMissing, read_manifest, resolve_data_dir
from models.train import ARCHS
from realtime.mel import MelConfig
from realtime.pose import FEATURES, Skeleton, encode

FORMAT = "choreo-dance-step-v1"
BANK_PER_STYLE = 64
# How the runtime draws a sampling model's noise (chosen on valid; see docs/dance.md): the
# normal noise is AR(1) with this frame-to-frame correlation (each frame's marginal is still
# N(0, 1)) and the Gumbel vector that picks the mixture component is kept with this probability
# per frame. Independent draws every frame make the dance jitter (FID_k x50 at T = 0.5).
SAMPLING = {"temperature": 0.5, "noise_correlation": 0.99, "component_hold": 0.95}
# The LSTM-MDN can settle into a still attractor after minutes (realtime.dance.runtime): when its
# bone directions move < 0.3 rad/s (healthy dancing: ~1.2) over ~2 s, the runtime zeroes its state.
STALL_GUARD = {"frames": 50, "min_speed": 0.3}
# Output smoothing of a sampling model's dance (realtime.dance.smoothing; chosen on valid): a 4 Hz
# low-pass on the pose features, about one frame of lag. Measured: FID_k 273 -> 48, PFC 1.30 -> 0.93.
OUTPUT_SMOOTHING = {"min_cutoff_hz": 4.0}
# Beat accent of every dance (realtime.dance.accent; chosen on valid): shown time runs at
# 0.9x on each beat and 1.1x half a beat later; the comparison's "no accent" row shows its effect.
BEAT_ACCENT = {"depth": 0.1}
# Foot pinning of every dance (realtime.dance.foot_pin; the FootPin defaults, first settings tried,
# checked on valid with seeds the evaluation does not use); the "no foot pin" row shows its effect.
FOOT_PIN = {"contact_height": 0.10, "pin_speed": 0.01, "max_stretch": 0.15, "release_decay": 0.5}


class StepGraph(nn.Module):
    """One frame of any dancer: its step inputs, then its states; its step outputs, then states."""

    def __init__(self, model) -> None:
        super().__init__()
        self.model = model
        self.n_inputs = len(model.step_inputs())

    def forward(self, *args):
        *outputs, new = self.model.step(*args[:self.n_inputs], list(args[self.n_inputs:]))
        return (*outputs, *new)


class WindowGraph(nn.Module):
    """Whole window, last frame's output: what recompute-per-frame inference costs.

    The latched anchors come in precomputed (ONNX has no cummax); that gather is negligible.
    """

    def __init__(self, model) -> None:
        super().__init__()
        self.model = model

    def forward(self, prev_pose, mel, beat, style, fired, anchor_valid, anchor):
        pred, _ = self.model(prev_pose, mel, beat, style, fired, anchor_valid, latched_anchor=anchor)
        return pred[:, -1]


def checkpoint_path(onnx_path: Path) -> Path:
    """Where an exported model's torch weights live: checkpoints/ beside it, so the installed
    package data (the .onnx and .json) never carries PyTorch files."""
    return onnx_path.parent / "checkpoints" / (onnx_path.stem + ".pt")


def load_checkpoint(path: Path):
    state = torch.load(path, weights_only=False, map_location="cpu")
    meta = state["meta"]
    weights = state["model"]
    config_type, model_type = ARCHS[meta["arch"]]
    model = model_type(config_type.from_dict(meta["config"]),
                       *(weights[name] for name in ("pose_mean", "pose_std", "mel_mean", "mel_std",
                                                    "link_lengths", "ancestry")))
    model.load_state_dict(weights)
    model.eval()
    return model, meta


def export_step(model, path: Path) -> list[str]:
    inputs = [torch.ones(shape) if name == "temperature" else torch.zeros(shape)
              for name, shape in model.step_inputs()]
    states = [torch.zeros(shape) for shape in model.state_shapes()]
    state_in = [f"state_in_{i}" for i in range(len(states))]
    state_out = [f"state_out_{i}" for i in range(len(states))]
    torch.onnx.export(StepGraph(model), tuple(inputs + states), str(path), dynamo=False,
                      input_names=[name for name, _ in model.step_inputs()] + state_in,
                      output_names=list(model.step_outputs) + state_out, opset_version=17)
    return state_in


def export_window(model, path: Path, frames: int) -> None:
    cfg = model.config
    example = (torch.zeros(1, frames, FEATURES), torch.zeros(1, frames, cfg.n_mels),
               torch.zeros(1, frames, cfg.beat_features), torch.zeros(1, frames, cfg.n_styles),
               torch.zeros(1, frames), torch.zeros(1, frames), torch.zeros(1, frames, FEATURES))
    names = ["prev_pose", "mel", "beat", "style", "fired", "anchor_valid", "anchor"]
    torch.onnx.export(WindowGraph(model), example, str(path), dynamo=False, input_names=names,
                      output_names=["output"], opset_version=17,
                      dynamic_axes={n: {1: "frames"} for n in names})


def anchor_bank(model, meta: dict, data: str | None, seed: int) -> dict:
    """Real beat poses per style from the training dances, normalised like the model's anchors.

    The generator's proposal is a regression to the mean; the runtime snaps it to one of these
    real key poses so the dance keeps its amplitude (see realtime.dance.runtime).
    """
    root = resolve_data_dir(data)
    skeleton = Skeleton.from_dict(meta["skeleton"])
    styles = {row["id"]: row["style"] for row in read_manifest(root)}
    rng = np.random.default_rng(seed)
    mean, std = model.pose_mean.numpy(), model.pose_std.numpy()
    pools: dict[str, list[np.ndarray]] = {}
    for dance_id in meta["train_ids"]:
        positions = np.load(root / "motion" / f"{dance_id}.npy")
        features = encode(positions, skeleton)
        beats = np.loadtxt(root / "beats" / f"{dance_id}.txt", ndmin=1)
        frames = np.round(beats * meta["fps"]).astype(int)
        frames = frames[(frames > 0) & (frames < len(features))]
        pools.setdefault(styles[dance_id], []).append((features[frames] - mean) / std)
    bank = {}
    for style, parts in pools.items():
        poses = np.concatenate(parts)
        pick = rng.choice(len(poses), size=min(BANK_PER_STYLE, len(poses)), replace=False)
        bank[style] = np.round(poses[np.sort(pick)].astype(np.float64), 3).tolist()
    return bank


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def metadata(model, meta: dict, onnx_path: Path, checkpoint: Path) -> dict:
    mel = MelConfig(sample_rate=22050, fps=meta["fps"]).describe()
    return {"format": FORMAT, "arch": meta["arch"], "onnx_file": onnx_path.name,
            "onnx_sha256": sha256(onnx_path), "fps": meta["fps"], "mel": mel,
            "styles": meta["styles"], "skeleton": meta["skeleton"], "config": meta["config"],
            "inputs": [name for name, _ in model.step_inputs()],
            "outputs": list(model.step_outputs),
            "sampling": SAMPLING if model.arch == "lstm_mdn" else None,
            "stall_guard": STALL_GUARD if model.arch == "lstm_mdn" else None,
            "output_smoothing": OUTPUT_SMOOTHING if model.arch == "lstm_mdn" else None,
            "beat_accent": BEAT_ACCENT,
            "foot_pin": FOOT_PIN,
            "trained_styles": meta.get("trained_styles", meta["styles"]),
            "state_shapes": [list(s) for s in model.state_shapes()],
            "receptive_field_frames": model.receptive_field(), "parameters": meta["parameters"],
            "seed_poses": {k: np.round(np.asarray(v, np.float64), 5).tolist()
                           for k, v in meta["seed_poses"].items()},
            "data_hash": meta["data_hash"],
            "train_command": meta["command"],
            "train_commands": meta.get("commands", [meta["command"]]),
            "git_revision": meta["git_revision"],
            "train_time_s": meta.get("train_time_s"), "epochs_trained": meta.get("epochs_done"),
            "train_ids": meta["train_ids"], "valid_ids": meta["valid_ids"],
            "checkpoint": str(checkpoint), "metrics": {}}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", default="runs/cdhc", help="training run folder")
    p.add_argument("--checkpoint", default="checkpoint.pt", help="file in the run folder")
    p.add_argument("--out", default="models/cdhc.onnx")
    p.add_argument("--window", type=int, default=0, help="also export a whole-window graph")
    p.add_argument("--data", default=None, help="Tang 2018 folder for the anchor bank")
    p.add_argument("--seed", type=int, default=0, help="seed for the anchor-bank sample")
    args = p.parse_args(argv)
    checkpoint = Path(args.run) / args.checkpoint
    if not checkpoint.is_file():
        print(f"error: no checkpoint at {checkpoint}", file=sys.stderr)
        return 2
    model, meta = load_checkpoint(checkpoint)
    train_meta = Path(args.run) / "train_meta.json"
    if train_meta.is_file():
        meta.update({k: v for k, v in json.loads(train_meta.read_text()).items()
                     if k in ("train_time_s",)})
    meta["epochs_done"] = torch.load(checkpoint, weights_only=False)["epoch"]
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    export_step(model, out)
    info = metadata(model, meta, out, checkpoint)
    try:
        info["anchor_bank"] = anchor_bank(model, meta, args.data, args.seed)
    except DataMissing as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    json_path = out.with_suffix(".json")
    if json_path.is_file():  # keep metrics measured on an earlier export of the same weights
        old = json.loads(json_path.read_text())
        if old.get("onnx_sha256") == info["onnx_sha256"]:
            info["metrics"] = old.get("metrics", {})
    json_path.write_text(json.dumps(info, separators=(",", ":")))  # compact: it holds the bank
    # the torch weights travel with the ONNX so every shipped model can be parity-tested
    weights = checkpoint_path(out)
    weights.parent.mkdir(exist_ok=True)
    torch.save({"model": model.state_dict(), "meta": meta, "epoch": meta["epochs_done"]}, weights)
    if args.window:
        export_window(model, out.with_name(out.stem + "_window.onnx"), args.window)
    print(f"wrote {out} ({out.stat().st_size / 1e6:.2f} MB) and {json_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
