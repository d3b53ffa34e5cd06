"""The planner: the dance network (LSTM-MDN or CDHC) stepped once per video frame in onnxruntime.

It predicts the next pose from the poses danced, the music heard, the beat and the style, and its
anchor generator proposes the pose for the next beat. In the generative path its own pose is shown;
with the motion matcher it is fed the captured motion being shown and its proposal helps choose the
next clip (realtime/dance/matcher.py). Both architectures share this one class.

Anchors: when a beat fires, the generator's proposal becomes the anchor the network steers to. A
regressor's proposal is a blur of the possible key poses, and a dance steered to blurs barely moves,
so by default ("bank") the proposal is snapped to one of the few real beat poses nearest to it, from
a bank of training beat poses shipped in the metadata (style drawn by the style weights; choice
seeded). "generated" uses the raw proposal, "off" never sets an anchor (the ablations in
models.evaluate). A caller may instead hold an anchor of its own (the matcher: the beat pose its clip
is heading to).

Sampling models (the LSTM-MDN) take their randomness as graph inputs: the planner draws the Gumbel
and normal noise from its own generator, seeded per dance, and sets the sampling temperature. The
metadata's "sampling" says how: the normal noise is AR(1) over frames (`noise_correlation`; each
frame's marginal stays N(0, 1)) and the component-picking Gumbel vector is kept from frame to frame
with probability `component_hold`; independent draws each frame make the dance jitter. `smooth=False`
draws independently.

A recurrent model fed its own poses can fall into a still attractor (after minutes of good dancing
the LSTM-MDN sometimes stood nearly still for minutes). The metadata's "stall_guard" catches it: when
the model's bone directions change by less than `min_speed` rad/s on average over about `frames`
frames, the recurrent state is zeroed (one visible step), at most once per 2 x `frames`. `kicks`
counts them. Fed captured motion, the planner cannot stall the show, so the matcher runs without it.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np
import onnxruntime as ort

from realtime.mel import MelConfig
from realtime.pose import FEATURES, UNIT_SLICE

FORMAT = "choreo-dance-step-v1"
ANCHOR_MODES = ("bank", "generated", "off")
BANK_CHOICES = 4          # snap to one of the 4 bank poses nearest the proposal
MATCH_DIMS = FEATURES - 3  # compare link directions + height, not the instantaneous root motion


class DanceModelError(RuntimeError):
    """A dance model is missing, corrupt, or does not match the runtime configuration."""


def load_metadata(model_path: Path) -> dict:
    json_path = model_path.with_suffix(".json")
    if not model_path.is_file():
        raise DanceModelError(f"dance model not found: {model_path}")
    if not json_path.is_file():
        raise DanceModelError(f"dance model metadata not found: {json_path}")
    try:
        meta = json.loads(json_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise DanceModelError(f"corrupt dance model metadata {json_path}: {error}") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise DanceModelError(f"{json_path} is not a {FORMAT} model description")
    digest = hashlib.sha256(model_path.read_bytes()).hexdigest()
    if digest != meta.get("onnx_sha256"):
        raise DanceModelError(f"corrupt dance model {model_path}: sha256 does not match {json_path.name}")
    return meta


def check_metadata(meta: dict, fps: int, mel: MelConfig, joint_names: list[str] | None) -> None:
    """Fail with one line naming the first mismatch between model and runtime."""
    if meta["fps"] != fps:
        raise DanceModelError(f"dance model was trained at {meta['fps']} fps, runtime runs at {fps} fps")
    expected = mel.describe()
    for key, value in expected.items():
        if meta["mel"].get(key) != value:
            raise DanceModelError(f"dance model mel parameter {key}={meta['mel'].get(key)!r} does not "
                                  f"match the runtime's {value!r}")
    if joint_names is not None and list(meta["skeleton"]["joint_names"]) != list(joint_names):
        raise DanceModelError("dance model skeleton joint order differs from the runtime skeleton")


class NetworkPlanner:
    """`process` once per video frame -> the network's next pose [64]; `proposal` is its generator's
    pose for the next beat (normalised), `reset` starts a new dance."""

    def __init__(self, model_path: Path, meta: dict, fps: int, anchor_mode: str = "bank",
                 seed: int = 0, temperature: float | None = None, smooth: bool = True,
                 stall_guard: bool = True) -> None:
        if anchor_mode not in ANCHOR_MODES:
            raise ValueError(f"anchor mode must be one of {', '.join(ANCHOR_MODES)}")
        self.model_path, self.meta, self._fps = model_path, meta, fps
        self.styles: list[str] = list(meta["styles"])
        options = ort.SessionOptions()
        options.intra_op_num_threads = 1
        options.inter_op_num_threads = 1
        options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        options.log_severity_level = 3
        try:
            self.session = ort.InferenceSession(str(model_path), options,
                                                providers=["CPUExecutionProvider"])
        except Exception as error:  # onnxruntime raises several unrelated types for bad files
            raise DanceModelError(f"cannot load dance model {model_path}: "
                                  f"{str(error).splitlines()[0]}") from None
        names = [i.name for i in self.session.get_inputs()]
        self._state_names = [n for n in names if n.startswith("state_in_")]
        if names[:len(meta["inputs"])] != meta["inputs"] or \
                len(self._state_names) != len(meta["state_shapes"]):
            raise DanceModelError(f"dance model {model_path} inputs do not match its metadata")
        self._output_names = [o.name for o in self.session.get_outputs()]
        self._n_outputs = len(meta["outputs"])
        self._samples = "gumbel" in names
        bad = f"{model_path.with_suffix('.json').name}: bad"
        if self._samples:
            try:
                self._mixtures = int(meta["config"]["mixtures"])
                sampling = meta.get("sampling") or {}
                default = float(sampling.get("temperature", 1.0))
                self._correlation = float(sampling.get("noise_correlation", 0.0)) if smooth else 0.0
                self._hold = float(sampling.get("component_hold", 0.0)) if smooth else 0.0
                if not (0.0 <= self._correlation < 1.0 and 0.0 <= self._hold <= 1.0):
                    raise ValueError("noise_correlation must be in [0, 1), component_hold in [0, 1]")
                self._innovation = math.sqrt(1.0 - self._correlation ** 2)
            except (KeyError, TypeError, ValueError, AttributeError):
                raise DanceModelError(f"{bad} sampling settings") from None
            temperature = default if temperature is None else temperature
            if not 0.0 <= float(temperature) <= 2.0:
                raise ValueError("sampling temperature must be within 0..2")
            self.temperature: float | None = float(temperature)
            self._temperature = np.array([[self.temperature]], np.float32)
        elif temperature is not None:
            raise ValueError(f"{model_path.name} does not sample: a temperature applies to "
                             f"sampling models (the LSTM-MDN) only")
        else:
            self.temperature = None
        guard = meta.get("stall_guard") if stall_guard else None
        try:
            self._guard = (max(1, int(guard["frames"])), float(guard["min_speed"])) if guard else None
        except (KeyError, TypeError, ValueError):
            raise DanceModelError(f"{bad} stall_guard settings") from None
        self.anchor_mode = anchor_mode
        self._bank = {name: np.asarray(poses, np.float32)
                      for name, poses in meta.get("anchor_bank", {}).items() if poses}
        if anchor_mode == "bank" and not self._bank:
            raise DanceModelError(f"dance model {model_path} has no anchor bank in its metadata")
        self.kicks = 0
        self.recoveries = 0
        self.seed = seed
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        """Start a new dance: zero state, no anchor; the seed picks the seed pose and the noise."""
        if seed is not None:
            self.seed = seed
        self._states = [np.zeros(s, np.float32) for s in self.meta["state_shapes"]]
        self._motion = np.inf  # running mean change of the model's bone directions, rad/s
        self._last_units: np.ndarray | None = None
        self._since_kick = 0
        self._anchor = np.zeros((1, FEATURES), np.float32)
        self._anchor_valid = np.zeros((1, 1), np.float32)
        self.proposal = np.zeros(FEATURES, np.float32)
        self._feed_beat = np.zeros((1, 4), np.float32)
        self._feed_fired = np.zeros((1, 1), np.float32)
        self._rng = np.random.default_rng(self.seed)
        self._noise_rng = np.random.default_rng((self.seed, 1))
        self._gumbel: np.ndarray | None = None
        self._noise: np.ndarray | None = None
        self.mixture: np.ndarray | None = None
        self._prev: np.ndarray | None = None

    @property
    def anchor_in_force(self) -> tuple[np.ndarray, float]:
        """The anchor (z) the last frame was conditioned on, and whether one was in force."""
        return self._anchor[0].copy(), float(self._anchor_valid[0, 0])

    def seed_pose(self, style: np.ndarray) -> np.ndarray:
        """A real training pose of the dominant style, picked by the seed, standing still."""
        poses = self.meta["seed_poses"]
        name = self.styles[int(np.argmax(style))]
        pool = poses.get(name) or next(iter(poses.values()))
        pose = np.asarray(pool[self.seed % len(pool)], np.float32).copy()
        pose[FEATURES - 3:] = 0.0  # start standing still: no velocity, no turn
        return pose[None]

    def _snap(self, proposal: np.ndarray, style: np.ndarray) -> np.ndarray:
        """A real beat pose near the proposal, from a style drawn by the style weights."""
        names = [n for n in self.styles if n in self._bank]
        weights = np.array([style[self.styles.index(n)] for n in names], np.float64)
        cdf = weights.cumsum()  # an inverse-CDF draw: rng.choice(p=...) costs 5x more per beat
        name = names[int(cdf.searchsorted(self._rng.random() * cdf[-1], side="right"))] \
            if cdf[-1] > 0 else names[0]
        bank = self._bank[name]
        distance = np.abs(bank[:, :MATCH_DIMS] - proposal[:MATCH_DIMS]).sum(1)
        nearest = np.argsort(distance)[:BANK_CHOICES]
        return bank[nearest[self._rng.integers(len(nearest))]][None].copy()

    def _watch_stall(self, features: np.ndarray) -> None:
        """Zero the recurrent state when the model's own motion has stalled (see the module doc)."""
        frames, min_speed = self._guard
        units = features[UNIT_SLICE]
        if self._last_units is not None:
            speed = float(np.abs(units - self._last_units).mean()) * 3.0 * self._fps
            self._motion = speed if not math.isfinite(self._motion) else \
                self._motion + (speed - self._motion) / frames
        self._last_units = units
        self._since_kick += 1
        if self._motion < min_speed and self._since_kick >= 2 * frames:
            self._states = [np.zeros(s, np.float32) for s in self.meta["state_shapes"]]
            self._since_kick, self._motion = 0, np.inf
            self.kicks += 1

    def process(self, mel_frame: np.ndarray, fired: bool, phase: float, period_s: float,
                style: np.ndarray, fed_pose: np.ndarray | None = None,
                anchor: np.ndarray | None = None) -> tuple[np.ndarray, bool]:
        """One frame -> (the network's pose [64], whether it had to restart: a non-finite output).

        `fed_pose`: the pose shown last frame, if not the network's own; `anchor`: a normalised
        beat pose to steer to instead of the anchor mode's."""
        if self._prev is None:
            self._prev = self.seed_pose(style)
        if fed_pose is not None:
            self._prev = np.asarray(fed_pose, np.float32).reshape(1, FEATURES)
        latch = False
        if anchor is not None:
            self._anchor[0] = anchor
            self._anchor_valid[:] = 1.0
        elif fired and self.anchor_mode != "off":
            self._anchor_valid[:] = 1.0
            if self.anchor_mode == "bank":
                self._anchor = self._snap(self.proposal, style)
            else:
                latch = True  # the graph latches its own proposal
        phase = min(max(float(phase), 0.0), 1.0)  # scalars: math, not numpy (per-frame cost)
        period = min(max(float(period_s), 0.2), 2.0)
        beat_vec = self._feed_beat  # feeds are preallocated: small numpy arrays cost per frame
        beat_vec[0] = (math.sin(2 * math.pi * phase), math.cos(2 * math.pi * phase), phase, period)
        self._feed_fired[0, 0] = 1.0 if latch else 0.0
        feeds = {"prev_pose": self._prev, "mel": np.asarray(mel_frame, np.float32).reshape(1, -1),
                 "beat": beat_vec, "style": style.reshape(1, -1), "fired": self._feed_fired,
                 "anchor_valid": self._anchor_valid, "anchor_in": self._anchor}
        if self._samples:
            rng = self._noise_rng
            if self._gumbel is None or rng.random() >= self._hold:
                self._gumbel = rng.gumbel(size=(1, self._mixtures)).astype(np.float32)
            fresh = rng.standard_normal((1, FEATURES), np.float32)
            self._noise = fresh if self._noise is None else \
                self._correlation * self._noise + self._innovation * fresh
            feeds["gumbel"], feeds["noise"] = self._gumbel, self._noise
            feeds["temperature"] = self._temperature
        feeds.update(zip(self._state_names, self._states))
        outputs = self.session.run(self._output_names, feeds)
        pose, anchor_out, proposal = outputs[0], outputs[1], outputs[2]
        if not math.isfinite(float(pose.sum())):  # keep the show going: restart the dance
            self.recoveries += 1
            self.reset()
            self._prev = self.seed_pose(style)
            return self._prev[0], True
        if self._samples:
            self.mixture = outputs[3]
        self._anchor, self._states, self._prev = anchor_out, outputs[self._n_outputs:], pose
        self.proposal = proposal[0]
        if self._guard is not None:
            self._watch_stall(pose[0])
        return pose[0], False
