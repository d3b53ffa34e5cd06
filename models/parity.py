"""ONNX step-by-step rollout vs the torch whole-sequence forward pass on the same inputs.

The ONNX graph dances freely through the runtime (its own poses fed back, anchors set by the
runtime); the poses it was fed and the anchors in force are then replayed through the torch model
in one pass. Equal outputs prove the streamed state and the export reproduce the trained network.
In "generated" anchor mode the graph's own latch is also checked against torch's `latch`.
A sampling model is compared on what its network computes, the mixture parameters of every frame
(the sample drawn from them depends only on the runtime's noise).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from models.cdhc import anchor_valid_mask, latch
from realtime.dance.runtime import BeatPhase, DanceRuntime


def rollout_parity(model, onnx_path: Path, mel: np.ndarray, beat: np.ndarray,
                   fired: np.ndarray, style: np.ndarray, anchor_mode: str = "bank") -> float:
    """Max |ONNX - torch| over all pose features or mixture parameters (and latched anchors) of
    len(mel) frames."""
    runtime = DanceRuntime(onnx_path, anchor_mode=anchor_mode, stall_guard=False,
                           motion="generated")  # the graph alone
    fed, produced, anchors, valid = [], [], [], []
    for k in range(len(mel)):
        planner = runtime.planner
        fed_pose = planner._prev if planner._prev is not None else planner.seed_pose(style)
        fed.append(fed_pose[0].copy())
        runtime.step(mel[k], BeatPhase(bool(fired[k]), float(beat[k, 2]), float(beat[k, 3])), style)
        produced.append(runtime.features.copy() if runtime.mixture is None else runtime.mixture[0].copy())
        anchors.append(runtime.anchor_in_force[0])
        valid.append(runtime.anchor_in_force[1])
    as_tensor = lambda x: torch.from_numpy(np.asarray(x, np.float32)[None])
    styles = as_tensor(np.repeat(style[None], len(mel), 0))
    with torch.no_grad():
        pred, generated = model(as_tensor(fed), as_tensor(mel), as_tensor(beat), styles,
                                as_tensor(fired), as_tensor(valid), latched_anchor=as_tensor(anchors))
        expected = pred if model.arch == "lstm_mdn" else model.denormalise(pred)
        error = float(np.abs(expected[0].numpy() - np.asarray(produced)).max())
        if anchor_mode == "generated":
            fired_t = as_tensor(fired)
            own = latch(generated, fired_t)[0].numpy()
            error = max(error, float(np.abs(own - np.asarray(anchors)).max()))
            assert np.array_equal(anchor_valid_mask(fired_t)[0].numpy(), np.asarray(valid))
    return error
