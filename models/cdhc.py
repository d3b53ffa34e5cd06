"""CDHC autoregressor after Listen to Dance, with causal beat-pose anchors and style conditioning.

Every temporal layer is a causal dilated conv that can run two ways with the same weights: over a
whole sequence (training, left zero padding) or one frame at a time with its past frames passed in
and out as explicit state (the exported ONNX step graph). Starting from zero state, the two agree.

Frame t sees the poses up to t-1, the mel frames up to t, the beat phase at t, the style weights
and the current anchor: the pose the anchor generator predicted, at the last beat, for the next beat.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import torch
from torch import nn

from models.dancer import Dancer
from models.losses import pose_losses, weighted_pose_loss
from realtime.pose import FEATURES

ENCODER_DILATIONS = (1, 3, 9, 27, 1, 3, 9, 27, 3, 3)
DECODER_DILATIONS = (1, 3, 9, 27, 3, 3)


@dataclass
class CDHCConfig:
    channels: int = 64
    encoder_dilations: tuple[int, ...] = ENCODER_DILATIONS
    decoder_dilations: tuple[int, ...] = DECODER_DILATIONS
    n_mels: int = 80
    n_styles: int = 4
    beat_features: int = 4
    kernel: int = 3

    def to_dict(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, data: dict) -> "CDHCConfig":
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in data.items()})


class CausalConv(nn.Module):
    """Conv1d that only looks back: (kernel - 1) * dilation past frames of state."""

    def __init__(self, c_in: int, c_out: int, kernel: int, dilation: int) -> None:
        super().__init__()
        self.conv = nn.Conv1d(c_in, c_out, kernel, dilation=dilation)
        self.past = (kernel - 1) * dilation
        self.c_in = c_in

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv(nn.functional.pad(x, (self.past, 0)))

    def step(self, x: torch.Tensor, state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """x [B, C, 1], state [B, C, past] -> y [B, C_out, 1], new state."""
        window = torch.cat([state, x], dim=2)
        return self.conv(window), window[:, :, 1:]


class CDHCBlock(nn.Module):
    """Causal dilated highway conv: out = g * relu(H2) + (1 - g) * x with g = sigmoid(H1).

    Listen to Dance writes g = tanh(H1); a sigmoid gate (DCTTS's highway form) keeps the carry
    weight in [0, 1], which stops 26 stacked blocks from amplifying during long rollouts.
    """

    def __init__(self, channels: int, kernel: int, dilation: int) -> None:
        super().__init__()
        self.conv = CausalConv(channels, 2 * channels, kernel, dilation)
        self.channels = channels

    def _mix(self, h: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        gate = torch.sigmoid(h[:, :self.channels])
        return gate * torch.relu(h[:, self.channels:]) + (1 - gate) * x

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self._mix(self.conv(x), x)

    def step(self, x, state):
        h, state = self.conv.step(x, state)
        return self._mix(h, x), state


def pointwise(c_in: int, c_out: int) -> nn.Conv1d:
    return nn.Conv1d(c_in, c_out, 1)


class Encoder(nn.Module):
    """Three 1x1 convs to `channels`, then CDHC blocks."""

    def __init__(self, c_in: int, channels: int, dilations, kernel: int) -> None:
        super().__init__()
        self.stem = nn.Sequential(pointwise(c_in, channels), nn.ReLU(), pointwise(channels, channels),
                                  nn.ReLU(), pointwise(channels, channels))
        self.blocks = nn.ModuleList(CDHCBlock(channels, kernel, d) for d in dilations)

    def forward(self, x):
        x = self.stem(x)
        for block in self.blocks:
            x = block(x)
        return x

    def step(self, x, states):
        x = self.stem(x)
        new = []
        for block, state in zip(self.blocks, states):
            x, state = block.step(x, state)
            new.append(state)
        return x, new


class CDHCDancer(Dancer):
    """Skeleton encoder + audio encoder, gated fusion, anchor/style injection, CDHC decoder."""

    arch = "cdhc"

    def __init__(self, config: CDHCConfig, pose_mean, pose_std, mel_mean, mel_std,
                 link_lengths, ancestry) -> None:
        super().__init__(pose_mean, pose_std, mel_mean, mel_std, link_lengths, ancestry)
        self.config = config
        c = config.channels
        self.skeleton_encoder = Encoder(FEATURES, c, config.encoder_dilations, config.kernel)
        audio_in = config.n_mels + config.beat_features + config.n_styles
        self.audio_encoder = Encoder(audio_in, c, config.encoder_dilations, config.kernel)
        self.audio_split = pointwise(c, 2 * c)
        self.skeleton_gate = pointwise(c, 2 * c)
        # anchor (normalised pose) + anchor-valid flag + style + beat features
        self.condition = pointwise(FEATURES + 1 + config.n_styles + config.beat_features, c)
        self.decoder = nn.ModuleList(CDHCBlock(c, config.kernel, d) for d in config.decoder_dilations)
        self.head = nn.Sequential(pointwise(c, c), nn.Tanh(), pointwise(c, c), nn.Tanh(),
                                  pointwise(c, c), nn.Tanh(), pointwise(c, FEATURES))
        self.anchor_generator = nn.Sequential(pointwise(2 * c + config.n_styles, c), nn.ReLU(),
                                              pointwise(c, c), nn.ReLU(), pointwise(c, FEATURES))

    def _audio_input(self, mel, beat, style):
        return torch.cat([(mel - self.mel_mean) / self.mel_std, beat, style], -1)

    def _fuse(self, e_skel, e_audio):
        c = self.config.channels
        a, s = self.audio_split(e_audio), self.skeleton_gate(e_skel)
        return torch.sigmoid(s[:, :c] + a[:, :c]) * torch.tanh(s[:, c:] + a[:, c:])

    def _anchor(self, e_skel, e_audio, style):
        return self.anchor_generator(torch.cat([e_skel, e_audio, style], 1))

    def _condition(self, anchor_z, valid, style, beat):
        return self.condition(torch.cat([anchor_z * valid, valid, style, beat], 1))

    def training_loss(self, pred_z, target) -> tuple[torch.Tensor, dict]:
        parts = pose_losses(self, pred_z, target)
        return weighted_pose_loss(parts), parts

    def feedback(self, pred_z) -> torch.Tensor:
        """What the dancer feeds back: its prediction (raw features)."""
        return self.denormalise(pred_z)

    # -- whole sequence ------------------------------------------------------------------------
    def forward(self, prev_pose, mel, beat, style, fired, anchor_valid, teacher_anchor=None,
                teacher_mix=None, latched_anchor=None):
        """Teacher-forced pass over [B, T, *] inputs (time last inside).

        prev_pose: raw features of frame t-1 at index t. fired: [B, T] beat frames.
        anchor_valid: [B, T] 1 where an anchor is in force. Training only: teacher_anchor [B, T, 64]
        (normalised true next-beat poses) replaces the latched, detached generator output where
        teacher_mix [B, 1, 1] is 1. latched_anchor [B, T, 64]: anchors already latched (export).
        Returns (pose_z [B, T, 64] prediction, anchor_z [B, T, 64] generator output per frame).
        """
        t = lambda x: x.transpose(1, 2)
        style_t = t(style)
        e_skel = self.skeleton_encoder(t(self.normalise(prev_pose)))
        e_audio = self.audio_encoder(t(self._audio_input(mel, beat, style)))
        generated = self._anchor(e_skel, e_audio, style_t)                # [B, 64, T]
        if latched_anchor is not None:
            anchor = t(latched_anchor)
        elif teacher_anchor is None:
            anchor = t(latch(t(generated), fired))
        else:
            own = latch(t(generated).detach(), fired)
            anchor = t(teacher_mix * teacher_anchor + (1 - teacher_mix) * own)
        x = self._fuse(e_skel, e_audio) + self._condition(anchor, anchor_valid[:, None], style_t, t(beat))
        for block in self.decoder:
            x = block(x)
        return t(self.head(x)), t(generated)

    # -- streaming -----------------------------------------------------------------------------
    def step_inputs(self) -> list[tuple[str, tuple[int, ...]]]:
        c = self.config
        return [("prev_pose", (1, FEATURES)), ("mel", (1, c.n_mels)), ("beat", (1, c.beat_features)),
                ("style", (1, c.n_styles)), ("fired", (1, 1)), ("anchor_valid", (1, 1)),
                ("anchor_in", (1, FEATURES))]

    step_outputs = ("pose", "anchor_out", "anchor_proposal")

    def state_shapes(self) -> list[tuple[int, int, int]]:
        c, k = self.config.channels, self.config.kernel
        dilations = (list(self.config.encoder_dilations) * 2 + list(self.config.decoder_dilations))
        return [(1, c, (k - 1) * d) for d in dilations]

    def step(self, prev_pose, mel, beat, style, fired, anchor_valid, anchor_in, states):
        """One frame, batch 1: inputs [1, F].

        Returns (pose raw [1, 64], anchor in force (z) [1, 64], this frame's generator proposal (z)
        [1, 64], states). With fired = 1 the proposal is latched; the runtime may instead pass its
        own anchor_in with fired = 0.
        """
        n_enc = len(self.config.encoder_dilations)
        col = lambda x: x[:, :, None]
        e_skel, s_skel = self.skeleton_encoder.step(col(self.normalise(prev_pose)), states[:n_enc])
        e_audio, s_audio = self.audio_encoder.step(col(self._audio_input(mel, beat, style)),
                                                   states[n_enc:2 * n_enc])
        generated = self._anchor(e_skel, e_audio, col(style))[:, :, 0]
        anchor = fired * generated + (1 - fired) * anchor_in
        x = self._fuse(e_skel, e_audio) + self._condition(col(anchor), col(anchor_valid), col(style),
                                                          col(beat))
        s_dec = []
        for block, state in zip(self.decoder, states[2 * n_enc:]):
            x, state = block.step(x, state)
            s_dec.append(state)
        pose = self.denormalise(self.head(x)[:, :, 0])
        return pose, anchor, generated, s_skel + s_audio + s_dec

    def receptive_field(self) -> int:
        k = self.config.kernel
        enc = sum((k - 1) * d for d in self.config.encoder_dilations)
        return 1 + enc + sum((k - 1) * d for d in self.config.decoder_dilations)


def latch(values: torch.Tensor, fired: torch.Tensor) -> torch.Tensor:
    """values [B, T, F], fired [B, T] -> value at the latest fired frame <= t (0 before the first)."""
    frames = values.shape[1]
    index = torch.arange(frames, device=values.device)[None].expand_as(fired)
    last = torch.where(fired > 0.5, index, torch.full_like(index, -1)).cummax(dim=1).values
    gathered = values.gather(1, last.clamp(min=0)[..., None].expand(-1, -1, values.shape[2]))
    return gathered * (last >= 0)[..., None]


def anchor_valid_mask(fired: torch.Tensor) -> torch.Tensor:
    """1 from the first beat frame on: no anchor exists before a beat has fired."""
    return (fired.cumsum(1) > 0).float()
