"""ONNX step-by-step rollout vs the torch whole-sequence forward pass on the same inputs.

The ONNX graph dances freely (its own poses fed back, anchors latched by the runtime); the poses it
was fed are then replayed through the torch model in one teacher-forced pass. Equal outputs prove
the streamed state, the anchor latch and the export reproduce the trained network exactly.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from models.cdhc import CDHCDancer, anchor_valid_mask
from realtime.dance.runtime import BeatPhase, DanceRuntime


def rollout_parity(model: CDHCDancer, onnx_path: Path, mel: np.ndarray, beat: np.ndarray,
                   fired: np.ndarray, style: np.ndarray) -> float:
    """Max |ONNX - torch| over all pose features of len(mel) frames."""
    runtime = DanceRuntime(onnx_path)
    fed, produced = [], []
    for k in range(len(mel)):
        fed_pose = runtime._prev if runtime._prev is not None else runtime._seed_pose(style)
        fed.append(fed_pose[0].copy())
        runtime.step(mel[k], BeatPhase(bool(fired[k]), float(beat[k, 2]), float(beat[k, 3])), style)
        produced.append(runtime.features.copy())
    as_tensor = lambda x: torch.from_numpy(np.asarray(x, np.float32)[None])
    fired_t = as_tensor(fired)
    with torch.no_grad():
        pred, _ = model(as_tensor(fed), as_tensor(mel), as_tensor(beat),
                        as_tensor(np.repeat(style[None], len(mel), 0)), fired_t,
                        anchor_valid_mask(fired_t))
        torch_pose = model.denormalise(pred)[0].numpy()
    return float(np.abs(torch_pose - np.asarray(produced)).max())
