"""What every dancer network shares: its normalisation statistics and the pose geometry."""

from __future__ import annotations

import torch
from torch import nn

from realtime.pose import N_LINKS, body_positions


class Dancer(nn.Module):
    """Buffers for the training statistics and skeleton, and the pose feature <-> z maps."""

    def __init__(self, pose_mean, pose_std, mel_mean, mel_std, link_lengths, ancestry) -> None:
        super().__init__()
        for name, value in (("pose_mean", pose_mean), ("pose_std", pose_std), ("mel_mean", mel_mean),
                            ("mel_std", mel_std), ("link_lengths", link_lengths),
                            ("ancestry", ancestry)):
            self.register_buffer(name, torch.as_tensor(value, dtype=torch.float32).clone())

    def normalise(self, features):
        """Raw pose features [..., 64] -> z-scored."""
        return (features - self.pose_mean) / self.pose_std

    def denormalise(self, z):
        """z-scored [..., 64] -> raw features with exact unit link vectors."""
        raw = z * self.pose_std + self.pose_mean
        units = raw[..., :3 * N_LINKS].reshape(raw.shape[:-1] + (N_LINKS, 3))
        units = units / (units.pow(2).sum(-1, keepdim=True) + 1e-12).sqrt()
        return torch.cat([units.flatten(-2), raw[..., 3 * N_LINKS:]], -1)

    def body(self, features):
        """Forward kinematics in the body frame (metres), same function as the runtime."""
        return body_positions(features, self.link_lengths, self.ancestry)
