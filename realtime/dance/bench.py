"""Dance step cost on one thread: streaming step graph vs recomputing the receptive field per frame.

`run(quick)` returns a JSON-able dict; `python -m realtime.dance.bench [--model PATH]` prints it. The recompute
baseline is the exported whole-window graph (models/<name>_window.onnx) over one receptive field,
which is how Listen to Dance ran inference (the whole history re-run for every new frame).
"""

from __future__ import annotations

import argparse
import json
import resource
import time
from pathlib import Path

import numpy as np
import onnxruntime as ort

from realtime.dance.foot_pin import FootPin
from realtime.dance.runtime import DEFAULT_MODEL, BeatPhase, DanceRuntime


def _percentiles(samples: list[float]) -> dict:
    ms = np.asarray(samples) * 1e3
    return {"median_ms": round(float(np.median(ms)), 4), "p99_ms": round(float(np.percentile(ms, 99)), 4)}


def run(quick: bool = True, model_path: Path = DEFAULT_MODEL, temperature: float | None = None,
        motion: str | None = None) -> dict:
    """The whole step (planner, matcher and its search, output stages) back to back."""
    runtime = DanceRuntime(model_path, temperature=temperature, motion=motion)
    rng = np.random.default_rng(0)
    frames = 300 if quick else 3000
    mel = rng.normal(-3.0, 2.0, (frames, 80)).astype(np.float32)
    style = np.full(len(runtime.styles), 1.0 / len(runtime.styles), np.float32)
    step_times, poses = [], []
    for k in range(frames):
        beat = BeatPhase(k % 12 == 0, (k % 12) / 12.0, 0.48)
        began = time.perf_counter()
        poses.append(runtime.step(mel[k], beat, style))
        step_times.append(time.perf_counter() - began)
    decision_times = []
    if runtime.matcher is not None:  # one clip choice (the search over the database), as it stands
        music = runtime._music.process(mel[-1])
        for _ in range(50 if quick else 200):
            began = time.perf_counter()
            runtime.matcher.costs(runtime._style, 1.0, music, runtime.planner.proposal, 0.48)
            decision_times.append(time.perf_counter() - began)
    pin = FootPin(runtime.skeleton)  # its share of the step, on the poses just danced
    pin_times = []
    for pose in poses:
        began = time.perf_counter()
        pin.process(pose)
        pin_times.append(time.perf_counter() - began)
    result = {"model": model_path.name, "motion": runtime.motion, "frames": frames,
              "step": _percentiles(step_times[10:]),
              "clip_switches": runtime.matcher.switches if runtime.matcher is not None else None,
              "decision": _percentiles(decision_times) if decision_times else None,
              "max_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
              "foot_pin_us": round(float(np.median(pin_times)) * 1e6, 1),
              "receptive_field_frames": runtime.meta["receptive_field_frames"],
              "parameters": runtime.meta["parameters"]}
    window_path = model_path.with_name(model_path.stem + "_window.onnx")
    if window_path.is_file():
        options = ort.SessionOptions()
        options.intra_op_num_threads = options.inter_op_num_threads = 1
        session = ort.InferenceSession(str(window_path), options, providers=["CPUExecutionProvider"])
        wanted = {i.name for i in session.get_inputs()}  # unused inputs are pruned at export
        # the receptive field (a recurrent model has none), and 1024 frames (41 s) of history
        # as Listen to Dance re-ran it
        widths = [("recompute_receptive_field", runtime.meta["receptive_field_frames"]),
                  ("recompute_1024_frames", 1024)]
        for label, width in [(label, width) for label, width in widths if width]:
            feeds = {"prev_pose": np.zeros((1, width, 64), np.float32),
                     "mel": rng.normal(-3.0, 2.0, (1, width, 80)).astype(np.float32),
                     "beat": np.zeros((1, width, 4), np.float32),
                     "style": np.tile(style, (1, width, 1)), "fired": np.zeros((1, width), np.float32),
                     "anchor_valid": np.zeros((1, width), np.float32),
                     "anchor": np.zeros((1, width, 64), np.float32)}
            feeds = {k: v for k, v in feeds.items() if k in wanted}
            times = []
            for _ in range(20 if quick else 100):
                began = time.perf_counter()
                session.run(None, feeds)
                times.append(time.perf_counter() - began)
            result[label] = {"frames": width, **_percentiles(times[2:])}
            result[f"speedup_vs_{label}"] = round(result[label]["median_ms"]
                                                  / result["step"]["median_ms"], 1)
    return result


if __name__ == "__main__":
    parser = argparse.ArgumentParser(prog="python -m realtime.dance.bench", description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=DEFAULT_MODEL, help="step model (.onnx; its "
                        "_window.onnx beside it, if exported, is the recompute baseline)")
    parser.add_argument("--motion", choices=["matched", "generated"], default=None,
                        help="captured motion chosen by the matcher, or the network's own poses "
                             "(default: matched where the motion database is shipped)")
    args = parser.parse_args()
    print(json.dumps(run(quick=False, model_path=args.model, motion=args.motion)))
