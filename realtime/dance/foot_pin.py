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

import numpy as np

from realtime.pose import Skeleton

LEG_JOINTS = (("L_hip", "L_knee", "L_ankle", "L_heel", "L_toe"),
              ("R_hip", "R_knee", "R_ankle", "R_heel", "R_toe"))
REACH_MARGIN = 1e-3  # metres short of a straight leg: the knee never snaps fully straight


def bend_leg(hip: np.ndarray, knee: np.ndarray, ankle: np.ndarray,
             target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two-bone IK: knee and ankle positions that put the ankle at `target` (or as near as the leg
    reaches) with the thigh and shin lengths of the given pose, the knee bending towards where it
    was."""
    thigh, shin = math.dist(hip, knee), math.dist(knee, ankle)
    reach = target - hip
    distance = math.hypot(*reach)
    direction = reach / max(distance, 1e-9)
    near, far = abs(thigh - shin) + REACH_MARGIN, thigh + shin - REACH_MARGIN
    distance = min(max(distance, near), far)
    pole = (knee - hip) - float(np.dot(knee - hip, direction)) * direction
    pole_length = math.hypot(*pole)
    if pole_length < 1e-6:  # a straight leg along the reach: keep the knee on the line
        return hip + direction * thigh, hip + direction * distance
    cos_hip = min(max((thigh * thigh + distance * distance - shin * shin) / (2 * thigh * distance), -1.0), 1.0)
    new_knee = hip + thigh * (cos_hip * direction + math.sqrt(1.0 - cos_hip * cos_hip) * pole / pole_length)
    return new_knee, hip + distance * direction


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
        self.reset()

    def reset(self) -> None:
        self.pins: list[np.ndarray | None] = [None, None]  # pinned ankle (x, z) per foot
        self._catch_up = [np.zeros(3), np.zeros(3)]         # shown ankle minus the model's, after a release
        self._last_ankles: list[np.ndarray | None] = [None, None]

    def process(self, positions: np.ndarray) -> np.ndarray:
        pose = np.asarray(positions, np.float64)
        out = None
        for foot, (hip, knee, ankle, heel, toe) in enumerate(self._legs):
            model_ankle = pose[ankle]
            last, self._last_ankles[foot] = self._last_ankles[foot], model_ankle
            down = min(pose[ankle, 1], pose[heel, 1], pose[toe, 1]) < self.contact_height
            pin = self.pins[foot]
            if pin is not None and (not down or math.hypot(model_ankle[0] - pin[0], model_ankle[2] - pin[1])
                                    > self.max_stretch):
                self._release(foot, model_ankle)
            elif pin is None and down and self.pins[1 - foot] is None and last is not None and \
                    math.hypot(model_ankle[0] - last[0], model_ankle[2] - last[2]) < self.pin_speed:
                shown = model_ankle + self._catch_up[foot]
                self.pins[foot] = np.array([shown[0], shown[2]])
                self._catch_up[foot] = np.zeros(3)
            pin = self.pins[foot]
            if pin is not None:
                target = np.array([pin[0], model_ankle[1], pin[1]])
            elif self._catch_up[foot].any():
                self._catch_up[foot] *= self.release_decay
                if np.abs(self._catch_up[foot]).max() < 1e-4:
                    self._catch_up[foot] = np.zeros(3)
                target = model_ankle + self._catch_up[foot]
            else:
                continue
            new_knee, new_ankle = bend_leg(pose[hip], pose[knee], model_ankle, target)
            if out is None:
                out = pose.copy()
            shift = new_ankle - model_ankle
            out[knee], out[ankle] = new_knee, new_ankle
            out[heel] += shift
            out[toe] += shift
        return positions if out is None else out.astype(np.float32)

    def _release(self, foot: int, model_ankle: np.ndarray) -> None:
        pin = self.pins[foot]
        self._catch_up[foot] = np.array([pin[0] - model_ankle[0], 0.0, pin[1] - model_ankle[2]])
        self.pins[foot] = None
