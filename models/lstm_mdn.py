"""Stacked-LSTM + mixture-density autoregressor after Follow the Music's style module.

Same inputs and anchors as the CDHC dancer (poses danced so far, causal mel, beat phase, style,
the beat-pose anchor), so data, export, runtime and evaluation are shared. Three LSTM layers: the
first sees poses and music only and feeds the anchor generator (so an anchor never depends on
itself); the anchor then joins the stream into layers two and three. The head is Follow the Music's
mixture density network: K Gaussians N(mu_k, sigma_k^2 I) over the normalised pose features.

Sampling is part of the network so the ONNX step graph is the whole live path: a component is
picked by Gumbel-max on logits / temperature, then pose = mu_k + temperature * sigma_k * noise.
The Gumbel and normal noise are inputs, drawn by the runtime's seeded generator (how: the
model's metadata "sampling"): deterministic for a seed, and the graph stays a pure function for
the parity test.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
from torch import nn

from models.cdhc import latch
from models.dancer import Dancer
from models.losses import pose_losses, weighted_pose_loss
from realtime.pose import FEATURES

LOG_SIGMA_RANGE = (-6.0, 1.5)  # keeps the likelihood finite on near-deterministic dimensions


@dataclass
class LSTMMDNConfig:
    hidden: int = 192
    layers: int = 3
    mixtures: int = 24
    dropout: float = 0.1
    n_mels: int = 80
    n_styles: int = 4
    beat_features: int = 4
    kinematic_weight: float = 0.1  # DanceAnyWay pose/velocity/knee terms on the mixture mean

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> "LSTMMDNConfig":
        """Known fields only: sampling settings moved to the export metadata (older checkpoints
        still carry a `default_temperature`)."""
        return cls(**{k: v for k, v in data.items() if k in cls.__dataclass_fields__})


class LSTMMDNDancer(Dancer):
    """LSTM layer 1 (poses + music) -> anchor generator; + anchor -> LSTM layers 2..n -> MDN."""

    arch = "lstm_mdn"

    def __init__(self, config: LSTMMDNConfig, pose_mean, pose_std, mel_mean, mel_std,
                 link_lengths, ancestry) -> None:
        super().__init__(pose_mean, pose_std, mel_mean, mel_std, link_lengths, ancestry)
        if config.layers < 2:
            raise ValueError("the LSTM-MDN needs at least 2 layers (the anchor enters after the first)")
        self.config = config
        h = config.hidden
        self.pose_in = nn.Linear(FEATURES, h)
        self.audio_in = nn.Linear(config.n_mels + config.beat_features + config.n_styles, h)
        self.context = nn.LSTM(h, h, 1, batch_first=True)
        self.anchor_generator = nn.Sequential(nn.Linear(h + config.n_styles, h), nn.ReLU(),
                                              nn.Linear(h, FEATURES))
        self.condition = nn.Linear(FEATURES + 1 + config.n_styles + config.beat_features, h)
        # one module per layer: each layer's (h, c) is its own graph input, no state slicing
        self.decoder = nn.ModuleList(nn.LSTM(h, h, 1, batch_first=True)
                                     for _ in range(config.layers - 1))
        self.dropout = nn.Dropout(config.dropout)
        self.mdn = nn.Linear(h, config.mixtures * (FEATURES + 2))

    # -- mixture -------------------------------------------------------------------------------
    def split(self, mixture: torch.Tensor):
        """[..., K*(F+2)] -> logits [..., K], means [..., K, F], log sigma [..., K]."""
        k = self.config.mixtures
        logits = mixture[..., :k]
        means = mixture[..., k:k + k * FEATURES].reshape(mixture.shape[:-1] + (k, FEATURES))
        log_sigma = mixture[..., k + k * FEATURES:]
        return logits, means, log_sigma

    def _mixture(self, hidden: torch.Tensor) -> torch.Tensor:
        k = self.config.mixtures
        raw = self.mdn(hidden)
        log_sigma = raw[..., k + k * FEATURES:].clamp(*LOG_SIGMA_RANGE)
        return torch.cat([raw[..., :k + k * FEATURES], log_sigma], -1)

    def sample(self, mixture, gumbel, noise, temperature):
        """Gumbel-max component choice at `temperature`, then mu + temperature * sigma * noise (z)."""
        logits, means, log_sigma = self.split(mixture)
        scores = logits / temperature.clamp(min=1e-3) + gumbel
        pick = (scores >= scores.max(-1, keepdim=True).values).float()[..., None, :]  # [..., 1, K]
        mean = (pick @ means)[..., 0, :]
        sigma = pick @ log_sigma.exp()[..., None]                                   # [..., 1, 1]
        return mean + temperature * sigma[..., 0] * noise

    def expected(self, mixture):
        logits, means, _ = self.split(mixture)
        return (logits.softmax(-1)[..., None] * means).sum(-2)

    def training_loss(self, mixture, target) -> tuple[torch.Tensor, dict]:
        """Mixture NLL per feature dimension + a small kinematic term on the mixture mean."""
        logits, means, log_sigma = self.split(mixture)
        y = self.normalise(target)[..., None, :]
        dims = FEATURES
        log_n = (-0.5 * ((y - means) ** 2).sum(-1) * torch.exp(-2 * log_sigma)
                 - dims * log_sigma - 0.5 * dims * math.log(2 * math.pi))
        nll = -torch.logsumexp(logits.log_softmax(-1) + log_n, -1).mean() / dims
        parts = pose_losses(self, self.expected(mixture), target)
        parts["nll"] = nll
        return nll + self.config.kinematic_weight * weighted_pose_loss(parts), parts

    def feedback(self, mixture) -> torch.Tensor:
        """What the dancer would feed back: a sample at temperature 1 (raw features)."""
        logits = mixture[..., :self.config.mixtures]
        gumbel = -torch.log(-torch.log(torch.rand_like(logits).clamp(1e-9, 1 - 1e-9)))
        noise = torch.randn(mixture.shape[:-1] + (FEATURES,))
        return self.denormalise(self.sample(mixture, gumbel, noise, torch.ones(())))

    # -- whole sequence ------------------------------------------------------------------------
    def _first_layer_input(self, prev_pose, mel, beat, style):
        audio = torch.cat([(mel - self.mel_mean) / self.mel_std, beat, style], -1)
        return torch.relu(self.pose_in(self.normalise(prev_pose)) + self.audio_in(audio))

    def _condition(self, context, anchor_z, valid, style, beat):
        return context + self.condition(torch.cat([anchor_z * valid, valid, style, beat], -1))

    def forward(self, prev_pose, mel, beat, style, fired, anchor_valid, teacher_anchor=None,
                teacher_mix=None, latched_anchor=None):
        """Teacher-forced pass over [B, T, *]; the same contract as CDHCDancer.forward.

        Returns (mixture [B, T, K*(F+2)], anchor generator output (z) [B, T, 64]).
        """
        context, _ = self.context(self._first_layer_input(prev_pose, mel, beat, style))
        generated = self.anchor_generator(torch.cat([context, style], -1))
        if latched_anchor is not None:
            anchor = latched_anchor
        elif teacher_anchor is None:
            anchor = latch(generated, fired)
        else:
            own = latch(generated.detach(), fired)
            anchor = teacher_mix * teacher_anchor + (1 - teacher_mix) * own
        x = self._condition(context, anchor, anchor_valid[..., None], style, beat)
        for layer in self.decoder:
            x, _ = layer(self.dropout(x))
        return self._mixture(x), generated

    # -- streaming -----------------------------------------------------------------------------
    def step_inputs(self) -> list[tuple[str, tuple[int, ...]]]:
        c = self.config
        return [("prev_pose", (1, FEATURES)), ("mel", (1, c.n_mels)), ("beat", (1, c.beat_features)),
                ("style", (1, c.n_styles)), ("fired", (1, 1)), ("anchor_valid", (1, 1)),
                ("anchor_in", (1, FEATURES)), ("gumbel", (1, c.mixtures)), ("noise", (1, FEATURES)),
                ("temperature", (1, 1))]

    step_outputs = ("pose", "anchor_out", "anchor_proposal", "mixture")

    def state_shapes(self) -> list[tuple[int, int, int]]:
        """(h, c) of every layer, first layer first."""
        return [(1, 1, self.config.hidden)] * (2 * self.config.layers)

    def step(self, prev_pose, mel, beat, style, fired, anchor_valid, anchor_in, gumbel, noise,
             temperature, states):
        """One frame, batch 1. Returns (sampled pose raw [1, 64], anchor in force (z), this frame's
        generator proposal (z), mixture [1, K*(F+2)], states [h1, c1, h2, c2, ...])."""
        x = self._first_layer_input(prev_pose, mel, beat, style)[:, None]
        context, (h1, c1) = self.context(x, (states[0], states[1]))
        generated = self.anchor_generator(torch.cat([context[:, 0], style], -1))
        anchor = fired * generated + (1 - fired) * anchor_in
        x = self._condition(context[:, 0], anchor, anchor_valid, style, beat)[:, None]
        new = [h1, c1]
        for i, layer in enumerate(self.decoder, start=1):
            x, (h, c) = layer(x, (states[2 * i], states[2 * i + 1]))
            new += [h, c]
        mixture = self._mixture(x[:, 0])
        pose = self.denormalise(self.sample(mixture, gumbel, noise, temperature))
        return pose, anchor, generated, mixture, new

    def receptive_field(self) -> None:
        """Recurrent: unbounded history in a fixed-size state."""
        return None
