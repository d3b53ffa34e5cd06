"""Pose losses shared by the dancers: feature L1, body-frame joint L1, velocity, knee (DanceAnyWay)."""

from __future__ import annotations

import torch

from realtime.pose import N_LINKS

KNEES = ((11, 12), (16, 17))  # (thigh link, shin link) indices: link j-1 ends at joint j


def knee_angles(features: torch.Tensor) -> torch.Tensor:
    units = features[..., :3 * N_LINKS].reshape(features.shape[:-1] + (N_LINKS, 3))
    cos = torch.stack([(units[..., a, :] * units[..., b, :]).sum(-1) for a, b in KNEES], -1)
    return torch.acos(cos.clamp(-0.999999, 0.999999))


def pose_losses(model, pred_z: torch.Tensor, target: torch.Tensor) -> dict:
    """Feature L1, body-frame joint L1 (m), velocity L1, knee angle + angular velocity (0.3/0.7)."""
    pred = model.denormalise(pred_z)
    feat = (model.normalise(pred) - model.normalise(target)).abs().mean()
    body_p, body_t = model.body(pred), model.body(target)
    position = (body_p - body_t).abs().mean()
    velocity = ((body_p[:, 1:] - body_p[:, :-1]) - (body_t[:, 1:] - body_t[:, :-1])).abs().mean()
    knee_p, knee_t = knee_angles(pred), knee_angles(target)
    knee = 0.3 * (knee_p - knee_t).abs().mean() + 0.7 * (
        (knee_p[:, 1:] - knee_p[:, :-1]) - (knee_t[:, 1:] - knee_t[:, :-1])).abs().mean()
    return {"feat": feat, "pos": position, "vel": velocity, "knee": knee}


def weighted_pose_loss(parts: dict) -> torch.Tensor:
    return parts["feat"] + 10.0 * parts["pos"] + 20.0 * parts["vel"] + parts["knee"]
