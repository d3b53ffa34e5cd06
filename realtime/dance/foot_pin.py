"""Foot pinning: a foot that is down and nearly still stays where it is until it lifts or the body
moves away from it, by bending its leg (two-bone IK), so bone lengths stay exact.

A sampling model moves both feet a little with the body, so the body accelerates while neither foot
holds the floor (EDGE's PFC measures it), which reads on stage as skating. This stage works on the
world joint positions on their way out (after forward kinematics), output only like the smoothing:
the model is fed back its own poses. Per foot, per frame:

- free -> pinned when the foot's lowest joint (ankle, heel, toe) is within `contact_height` of the
  floor and its ankle moves less than `pin_speed` (m/frame) horizontally; one foot at a time, so
  the dancer always has a foot to step with.
- pinned: the ankle keeps the pinned floor position (its height still follows the model); the knee
  bends in the plane of the model's own knee, the heel and toe keep their offsets from the ankle.
  Out of the leg's reach, the ankle stops at the end of the straightened leg.
- pinned -> free when the foot lifts above `contact_height`, or the model's ankle has moved more
  than `max_stretch` metres from the pin; the shown ankle then catches up with the model's, its
  offset shrinking by `release_decay` per frame (a quick step, no jump).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from realtime.pose import Skeleton

LEG_JOINTS = (("L_hip", "L_knee", "L_ankle", "L_heel", "L_toe"),
              ("R_hip", "R_knee", "R_ankle", "R_heel", "R_toe"))
REACH_MARGIN = 1e-3  # metres short of a straight leg: the knee never snaps fully straight


Vector = tuple[float, float, float]


def bend_leg(hip: Sequence[float], knee: Sequence[float], ankle: Sequence[float],
             target: Sequence[float]) -> tuple[Vector, Vector]:
    """Two-bone IK: knee and ankle positions that put the ankle at `target` (or as near as the leg
    reaches) with the thigh and shin lengths of the given pose, the knee bending towards where it
    was. Plain floats: numpy's per-call cost on 3-vectors is most of the work at this size."""
    hx, hy, hz = hip
    thigh, shin = math.dist(hip, knee), math.dist(knee, ankle)
    rx, ry, rz = target[0] - hx, target[1] - hy, target[2] - hz
    distance = math.sqrt(rx * rx + ry * ry + rz * rz)
    scale = 1.0 / max(distance, 1e-9)
    ux, uy, uz = rx * scale, ry * scale, rz * scale
    distance = min(max(distance, abs(thigh - shin) + REACH_MARGIN), thigh + shin - REACH_MARGIN)
    new_ankle = (hx + distance * ux, hy + distance * uy, hz + distance * uz)
    kx, ky, kz = knee[0] - hx, knee[1] - hy, knee[2] - hz
    along = kx * ux + ky * uy + kz * uz
    px, py, pz = kx - along * ux, ky - along * uy, kz - along * uz
    pole_length = math.sqrt(px * px + py * py + pz * pz)
    if pole_length < 1e-6:  # a straight leg along the reach: keep the knee on the line
        return (hx + thigh * ux, hy + thigh * uy, hz + thigh * uz), new_ankle
    cos_hip = min(max((thigh * thigh + distance * distance - shin * shin) / (2 * thigh * distance), -1.0), 1.0)
    a, b = thigh * cos_hip, thigh * math.sqrt(1.0 - cos_hip * cos_hip) / pole_length
    return (hx + a * ux + b * px, hy + a * uy + b * py, hz + a * uz + b * pz), new_ankle


class FootPin:
    """`process(positions [21, 3])` once per frame, `reset()` between dances."""

    def __init__(self, skeleton: Skeleton, contact_height: float = 0.10, pin_speed: float = 0.01,
                 max_stretch: float = 0.15, release_decay: float = 0.5) -> None:
        if not (contact_height > 0 and pin_speed >= 0 and max_stretch > 0 and 0 <= release_decay < 1):
            raise ValueError("foot pin needs contact_height > 0, pin_speed >= 0, max_stretch > 0 and "
                             "0 <= release_decay < 1")
        self.contact_height, self.pin_speed = contact_height, pin_speed
        self.max_stretch, self.release_decay = max_stretch, release_decay
        self._legs = [tuple(skeleton.index(name) for name in leg) for leg in LEG_JOINTS]
        self._leg_rows = np.array([j for leg in self._legs for j in leg])  # 10 joints, read at once
        self.reset()

    def reset(self) -> None:
        self.pins: list[tuple[float, float] | None] = [None, None]  # pinned ankle (x, z) per foot
        self._catch_up: list[tuple[float, float] | None] = [None, None]  # shown minus model ankle (x, z)
        self._last_ankles: list[Sequence[float] | None] = [None, None]

    def process(self, positions: np.ndarray) -> np.ndarray:
        rows = positions[self._leg_rows].tolist()
        out = None
        for foot in (0, 1):
            hip, knee, ankle, heel, toe = rows[5 * foot:5 * foot + 5]
            last, self._last_ankles[foot] = self._last_ankles[foot], ankle
            down = min(ankle[1], heel[1], toe[1]) < self.contact_height
            pin = self.pins[foot]
            if pin is not None and (not down or math.hypot(ankle[0] - pin[0], ankle[2] - pin[1])
                                    > self.max_stretch):
                self._catch_up[foot] = (pin[0] - ankle[0], pin[1] - ankle[2])
                self.pins[foot] = pin = None
            elif pin is None and down and self.pins[1 - foot] is None and last is not None and \
                    math.hypot(ankle[0] - last[0], ankle[2] - last[2]) < self.pin_speed:
                gap = self._catch_up[foot] or (0.0, 0.0)
                self.pins[foot] = pin = (ankle[0] + gap[0], ankle[2] + gap[1])
                self._catch_up[foot] = None
            if pin is not None:
                target = (pin[0], ankle[1], pin[1])
            elif self._catch_up[foot] is not None:
                gap = self._catch_up[foot]
                gap = (gap[0] * self.release_decay, gap[1] * self.release_decay)
                self._catch_up[foot] = gap if max(abs(gap[0]), abs(gap[1])) >= 1e-4 else None
                target = (ankle[0] + gap[0], ankle[1], ankle[2] + gap[1])
            else:
                continue
            new_knee, new_ankle = bend_leg(hip, knee, ankle, target)
            if out is None:
                out = positions.copy()
            _, j_knee, j_ankle, j_heel, j_toe = self._legs[foot]
            out[j_knee] = new_knee
            out[j_ankle] = new_ankle
            shift = (new_ankle[0] - ankle[0], new_ankle[1] - ankle[1], new_ankle[2] - ankle[2])
            out[j_heel] = (heel[0] + shift[0], heel[1] + shift[1], heel[2] + shift[2])
            out[j_toe] = (toe[0] + shift[0], toe[1] + shift[1], toe[2] + shift[2])
        return positions if out is None else out
