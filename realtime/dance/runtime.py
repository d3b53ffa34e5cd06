"""The dance runtime: owns the ONNX step session, its recurrent state and the beat-pose anchors.

One `step` per video frame: a mel frame, the beat phase at the end of that frame and the style
weights go in; the pose for this frame (world metres, skeleton.json order) comes out. This class is
the only thing the live show talks to; it needs numpy and onnxruntime only.

Anchors: when a beat fires, the network's anchor generator has proposed the pose for the next beat
(from the poses danced, the music heard and the style). A regressor's proposal is a blur of the
possible key poses, and a dance steered to blurs barely moves, so by default ("bank") the runtime
snaps the proposal to one of the few real beat poses nearest to it, from a bank of training beat
poses shipped in the metadata (style drawn by the style weights; choice seeded). "generated" uses
the raw proposal, "off" never sets an anchor (the ablations in models.evaluate).

Sampling models (the LSTM-MDN) take their randomness as graph inputs: the runtime draws the Gumbel
and normal noise from its own generator, seeded per dance, and sets the sampling temperature. The
metadata's "sampling" says how: the normal noise is AR(1) over frames (`noise_correlation`; each
frame's marginal stays N(0, 1)) and the component-picking Gumbel vector is kept from frame to frame
with probability `component_hold`; independent draws each frame make the dance jitter. `smooth=False`
draws independently (the ablation in models.evaluate).

A recurrent model can fall into a still attractor: after minutes of good dancing the LSTM-MDN
sometimes stands nearly still (0.04 m/s) for minutes. The metadata's "stall_guard" catches it: when
the model's own bone directions (before the energy control) change by less than `min_speed` rad/s
on average over about `frames` frames, the recurrent state is zeroed, which restarts the dance from
the current pose (one visible step), at most once per 2 x `frames`. `kicks` counts them;
`stall_guard=False` turns it off.

The metadata's "output_smoothing" (realtime/dance/smoothing.py) low-passes the poses on their way
out (not the poses fed back to the model); `output_smoothing=False` turns it off, a dict overrides it.
Then its "beat_accent" (realtime/dance/accent.py) time-warps them so the dance slows into each beat;
`beat_accent=False` turns it off, a dict overrides it. Last, after forward kinematics, its "foot_pin"
(realtime/dance/foot_pin.py) holds a planted foot on the floor; `foot_pin=False` turns it off, a
dict overrides it.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnxruntime as ort

from realtime.dance.accent import BeatAccent
from realtime.dance.foot_pin import FootPin
from realtime.dance.smoothing import OneEuroSmoother
from realtime.mel import MelConfig
from realtime.pose import FEATURES, HEIGHT, TURN, UNIT_SLICE, VELOCITY, RootIntegrator, Skeleton

FORMAT = "choreo-dance-step-v1"
DEFAULT_MODEL = Path(__file__).resolve().parents[2] / "models" / "lstm_mdn.onnx"
ANCHOR_MODES = ("bank", "generated", "off")
BANK_CHOICES = 4          # snap to one of the 4 bank poses nearest the proposal
MATCH_DIMS = FEATURES - 3  # compare link directions + height, not the instantaneous root motion


class DanceModelError(RuntimeError):
    """A dance model is missing, corrupt, or does not match the runtime configuration."""


@dataclass(frozen=True)
class BeatPhase:
    """Beat information at the end of one video frame."""

    fired: bool        # a beat fired during this frame: latch a new anchor
    phase: float       # 0..1 from the last beat to the next
    period_s: float    # current beat period


def parse_style(spec: str | dict | np.ndarray | None, styles: list[str]) -> np.ndarray:
    """'waltz', 'cha-cha=0.5,waltz=0.5', a {name: weight} dict or a weight vector -> weights (sum 1)."""
    if spec is None or (isinstance(spec, str) and not spec.strip()):
        weights = np.ones(len(styles))
    elif isinstance(spec, np.ndarray) or isinstance(spec, (list, tuple)):
        weights = np.asarray(spec, dtype=np.float64)
        if weights.shape != (len(styles),):
            raise ValueError(f"style weights need {len(styles)} values ({', '.join(styles)})")
    else:
        if isinstance(spec, str):
            pairs = {}
            for part in spec.split(","):
                name, _, value = part.partition("=")
                try:
                    pairs[name.strip()] = float(value) if value else 1.0
                except ValueError:
                    raise ValueError(f"bad style weight {part!r} (use name=weight)") from None
            spec = pairs
        unknown = [name for name in spec if name not in styles]
        if unknown:
            raise ValueError(f"unknown style {unknown[0]!r}; known: {', '.join(styles)}")
        weights = np.array([float(spec.get(name, 0.0)) for name in styles])
    if not np.all(np.isfinite(weights)) or np.any(weights < 0) or weights.sum() <= 0:
        raise ValueError("style weights must be finite, >= 0 and not all zero")
    return (weights / weights.sum()).astype(np.float32)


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


class DanceRuntime:
    """Streaming dancer: `step` once per video frame, `reset` between songs."""

    def __init__(self, model_path: str | Path = DEFAULT_MODEL, fps: int = 25,
                 mel_config: MelConfig | None = None, joint_names: list[str] | None = None,
                 anchor_mode: str = "bank", seed: int = 0, temperature: float | None = None,
                 smooth: bool = True, stall_guard: bool = True,
                 output_smoothing: bool | dict = True, beat_accent: bool | dict = True,
                 foot_pin: bool | dict = True) -> None:
        if anchor_mode not in ANCHOR_MODES:
            raise ValueError(f"anchor mode must be one of {', '.join(ANCHOR_MODES)}")
        self.model_path = Path(model_path)
        self.meta = load_metadata(self.model_path)
        mel_config = mel_config or MelConfig(sample_rate=22050, fps=fps)
        check_metadata(self.meta, fps, mel_config, joint_names)
        self.skeleton = Skeleton.from_dict(self.meta["skeleton"])
        self.styles: list[str] = list(self.meta["styles"])
        options = ort.SessionOptions()
        options.intra_op_num_threads = 1
        options.inter_op_num_threads = 1
        options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        options.log_severity_level = 3
        try:
            self.session = ort.InferenceSession(str(self.model_path), options,
                                                providers=["CPUExecutionProvider"])
        except Exception as error:  # onnxruntime raises several unrelated types for bad files
            raise DanceModelError(f"cannot load dance model {self.model_path}: "
                                  f"{str(error).splitlines()[0]}") from None
        names = [i.name for i in self.session.get_inputs()]
        self._state_names = [n for n in names if n.startswith("state_in_")]
        if names[:len(self.meta["inputs"])] != self.meta["inputs"] or \
                len(self._state_names) != len(self.meta["state_shapes"]):
            raise DanceModelError(f"dance model {self.model_path} inputs do not match its metadata")
        self._output_names = [o.name for o in self.session.get_outputs()]
        self._n_outputs = len(self.meta["outputs"])
        self._samples = "gumbel" in names
        if self._samples:
            try:
                self._mixtures = int(self.meta["config"]["mixtures"])
                sampling = self.meta.get("sampling") or {}
                default = float(sampling.get("temperature", 1.0))
                self._correlation = float(sampling.get("noise_correlation", 0.0)) if smooth else 0.0
                self._hold = float(sampling.get("component_hold", 0.0)) if smooth else 0.0
                if not (0.0 <= self._correlation < 1.0 and 0.0 <= self._hold <= 1.0):
                    raise ValueError("noise_correlation must be in [0, 1), component_hold in [0, 1]")
                self._innovation = math.sqrt(1.0 - self._correlation ** 2)
            except (KeyError, TypeError, ValueError, AttributeError):
                raise DanceModelError(f"{self.model_path.with_suffix('.json').name}: bad sampling "
                                      f"settings") from None
            temperature = default if temperature is None else temperature
            if not 0.0 <= float(temperature) <= 2.0:
                raise ValueError("sampling temperature must be within 0..2")
            self.temperature = float(temperature)
            self._temperature = np.array([[self.temperature]], np.float32)
        elif temperature is not None:
            raise ValueError(f"{self.model_path.name} does not sample: a temperature applies to "
                             f"sampling models (the LSTM-MDN) only")
        else:
            self.temperature = None
        guard = self.meta.get("stall_guard") if stall_guard else None
        try:
            self._guard = (max(1, int(guard["frames"])), float(guard["min_speed"])) if guard else None
        except (KeyError, TypeError, ValueError):
            raise DanceModelError(f"{self.model_path.with_suffix('.json').name}: bad stall_guard "
                                  f"settings") from None
        self.kicks = 0
        self._fps = fps
        settings = self.meta.get("output_smoothing") if output_smoothing is True else \
            (output_smoothing or None)
        try:
            self._smoother = OneEuroSmoother(fps, **settings) if settings else \
                OneEuroSmoother(fps, None)
        except (TypeError, ValueError) as error:
            raise DanceModelError(f"{self.model_path.with_suffix('.json').name}: bad output_smoothing "
                                  f"settings ({error})") from None
        self.output_smoothing = settings or None
        settings = self.meta.get("beat_accent") if beat_accent is True else (beat_accent or None)
        try:
            self._accent = BeatAccent(fps, **(settings or {"depth": 0.0}))
        except (TypeError, ValueError) as error:
            raise DanceModelError(f"{self.model_path.with_suffix('.json').name}: bad beat_accent "
                                  f"settings ({error})") from None
        self.beat_accent = settings if self._accent.depth else None
        settings = self.meta.get("foot_pin") if foot_pin is True else (foot_pin or None)
        try:
            self._foot_pin = FootPin(self.skeleton, **settings) if settings else None
        except (TypeError, ValueError) as error:
            raise DanceModelError(f"{self.model_path.with_suffix('.json').name}: bad foot_pin "
                                  f"settings ({error})") from None
        self.foot_pin = settings or None
        self.anchor_mode = anchor_mode
        self._bank = {name: np.asarray(poses, np.float32)
                      for name, poses in self.meta.get("anchor_bank", {}).items() if poses}
        if anchor_mode == "bank" and not self._bank:
            raise DanceModelError(f"dance model {self.model_path} has no anchor bank in its metadata")
        self.seed = seed
        self.recoveries = 0
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        """Start a new dance: zero state, no anchor, a seed pose picked by `seed`."""
        if seed is not None:
            self.seed = seed
        self._states = [np.zeros(s, np.float32) for s in self.meta["state_shapes"]]
        self._motion = np.inf  # running mean joint speed of the model's output, m/s
        self._last_units: np.ndarray | None = None
        self._since_kick = 0
        self._anchor = np.zeros((1, FEATURES), np.float32)
        self._anchor_valid = np.zeros((1, 1), np.float32)
        self._proposal = np.zeros((1, FEATURES), np.float32)
        self._feed_beat = np.zeros((1, 4), np.float32)
        self._feed_fired = np.zeros((1, 1), np.float32)
        self._rng = np.random.default_rng(self.seed)
        self._noise_rng = np.random.default_rng((self.seed, 1))
        self._gumbel: np.ndarray | None = None
        self._noise: np.ndarray | None = None
        self.mixture: np.ndarray | None = None
        self._prev = None
        self._style: np.ndarray | None = None
        self._settled: np.ndarray | None = None
        self._integrator = RootIntegrator(self.skeleton)
        self._smoother.reset()
        self._accent.reset()
        if self._foot_pin is not None:
            self._foot_pin.reset()
        self.frame = 0
        self.features = np.zeros(FEATURES, np.float32)
        self._centre: np.ndarray | None = None

    ENERGY_CENTRE_FRAMES = 25  # the pose energy scales around: a running mean over about 1 s
    STYLE_FADE_FRAMES = 6      # style changes glide: 95 % of the way in 18 frames (0.7 s at 25 fps)

    def _energised(self, features: np.ndarray, energy: float) -> np.ndarray:
        """Scale the motion around its running centre (bone directions, pelvis height, travel and
        turn). Output only: the model is fed back its own poses, so its dynamics are unchanged; FK
        renormalises the bone vectors, so bone lengths stay exact."""
        if self._centre is None:
            self._centre = features.astype(np.float64)
        self._centre += (features - self._centre) / self.ENERGY_CENTRE_FRAMES
        if energy == 1.0:
            return features
        out = features.copy()
        for part in (UNIT_SLICE, slice(HEIGHT, HEIGHT + 1)):
            out[part] = self._centre[part] + energy * (features[part] - self._centre[part])
        out[VELOCITY] = energy * features[VELOCITY]
        out[TURN] = energy * features[TURN]
        return out

    @property
    def anchor_in_force(self) -> tuple[np.ndarray, float]:
        """The anchor (z) the last frame was conditioned on, and whether one was in force."""
        return self._anchor[0].copy(), float(self._anchor_valid[0, 0])

    def _seed_pose(self, style: np.ndarray) -> np.ndarray:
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
        distance = np.abs(bank[:, :MATCH_DIMS] - proposal[:, :MATCH_DIMS]).sum(1)
        nearest = np.argsort(distance)[:BANK_CHOICES]
        return bank[nearest[self._rng.integers(len(nearest))]][None].copy()

    def _watch_stall(self, features: np.ndarray) -> None:
        """Zero the recurrent state when the model's own motion has stalled (see the module doc).

        Motion = mean change of the bone directions, rad/s: the model's output before the energy
        control, without forward kinematics (per-frame cost)."""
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

    def step(self, mel_frame: np.ndarray, beat: BeatPhase,
             style_weights: np.ndarray | str | dict | None = None, energy: float = 1.0) -> np.ndarray:
        """One video frame -> pose [21, 3] float32 (metres, y up, skeleton.json order).

        `energy` (0..2, 1 = as trained) scales how far the output moves from its running centre."""
        target = parse_style(style_weights, self.styles) if not (
            isinstance(style_weights, np.ndarray) and style_weights.dtype == np.float32
            and style_weights.shape == (len(self.styles),)) else style_weights
        if self._prev is None:
            self._style, self._settled = target.copy(), target
            self._prev = self._seed_pose(target)
        elif not (target is self._settled and not target.flags.writeable) and \
                not np.array_equal(target, self._style):
            # a style change crossfades, never jumps
            self._style += (target - self._style) / self.STYLE_FADE_FRAMES
            if np.abs(target - self._style).max() < 1e-3:
                self._style[:] = target
                self._settled = target  # the engine passes one read-only array while nothing changes
        style = self._style
        fired = bool(beat.fired) and self.anchor_mode != "off"
        if fired:
            self._anchor_valid[:] = 1.0
            if self.anchor_mode == "bank":
                self._anchor = self._snap(self._proposal, style)
                fired = False  # the graph keeps our anchor instead of latching its proposal
        phase = min(max(float(beat.phase), 0.0), 1.0)  # scalars: math, not numpy (per-frame cost)
        period = min(max(float(beat.period_s), 0.2), 2.0)
        beat_vec = self._feed_beat  # feeds are preallocated: small numpy arrays cost per frame
        beat_vec[0] = (math.sin(2 * math.pi * phase), math.cos(2 * math.pi * phase), phase, period)
        self._feed_fired[0, 0] = 1.0 if fired else 0.0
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
        pose, anchor, self._proposal = outputs[0], outputs[1], outputs[2]
        states = outputs[self._n_outputs:]
        if self._samples:
            self.mixture = outputs[3]
        if not math.isfinite(float(pose.sum())):  # keep the show going: restart the dance in place
            self.recoveries += 1
            xz, theta = self._integrator.xz, self._integrator.theta
            self.reset()
            self._integrator = RootIntegrator(self.skeleton, xz, theta)
            self._prev = self._seed_pose(style)
            pose = self._prev
        else:
            self._anchor, self._states, self._prev = anchor, states, pose
        self.features = pose[0]
        if self._guard is not None:
            self._watch_stall(self.features)
        self.frame += 1
        shown = self._energised(pose[0], min(max(float(energy), 0.0), 2.0))
        shown = self._accent.process(self._smoother.process(shown), phase, period)
        world = self._integrator.process(shown)
        return world if self._foot_pin is None else self._foot_pin.process(world)
