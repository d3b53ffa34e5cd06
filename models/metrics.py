"""Dance metrics on 21-joint world positions [T, 21, 3] (metres, y up, 25 fps), numpy + scipy.

Adaptations (stated in the evaluation table):
- FID_k: AIST++ kinetic features per joint (mean horizontal and vertical kinetic energy of the
  joint velocity, mean acceleration magnitude) -> 21 x 3 = 63 dims, velocities in m/s at our fps.
- FID_g: 32 boolean Mueller-style relations defined on our 21 marker joints (list in
  GEOMETRIC_NAMES), in the body heading frame, thresholds in units of the upper-arm length;
  averaged over time. AIST++'s own 32 relations name SMPL joints we do not have.
- Both z-scored with the reference (real) set's mean/std, then the Frechet distance; dimensions
  constant in the reference are dropped (two relations never occur in the real valid clips).
- BAS (Bailando): smoothing sigma 5 frames and match sigma 3 frames at 60 fps -> 2.08 and 1.25
  frames at 25 fps.
- PFC (EDGE): root acceleration (up clamped >= 0, normalised by its max) x min horizontal speed of
  the left ankle/toe x the same on the right, mean x 1e4; speeds in m/frame at 25 fps.
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy import linalg
from scipy.ndimage import gaussian_filter1d
from scipy.signal import argrelextrema

from realtime.pose import rotation_y

FPS = 25
J = {name: i for i, name in enumerate(
    ["pelvis", "spine", "head", "L_shoulder", "L_elbow", "L_forearm", "L_hand", "R_shoulder",
     "R_elbow", "R_forearm", "R_hand", "L_hip", "L_knee", "L_ankle", "L_heel", "L_toe", "R_hip",
     "R_knee", "R_ankle", "R_heel", "R_toe"])}


def kinetic_features(positions: np.ndarray, fps: int = FPS) -> np.ndarray:
    """63-d: per joint mean horizontal KE, mean vertical KE, mean acceleration magnitude."""
    velocity = np.diff(positions, axis=0) * fps
    acceleration = np.diff(velocity, axis=0) * fps
    horizontal = 0.5 * (velocity[..., 0] ** 2 + velocity[..., 2] ** 2).mean(0)
    vertical = 0.5 * (velocity[..., 1] ** 2).mean(0)
    energy = np.linalg.norm(acceleration, axis=-1).mean(0)
    return np.stack([horizontal, vertical, energy], -1).reshape(-1)


def facing(positions: np.ndarray) -> np.ndarray:
    """Heading angle per frame from the hips (same rule as realtime.pose.heading)."""
    return np.arctan2(-(positions[:, J["L_hip"], 2] - positions[:, J["R_hip"], 2]),
                      positions[:, J["L_hip"], 0] - positions[:, J["R_hip"], 0])


def body_frame(positions: np.ndarray) -> np.ndarray:
    """Positions relative to the pelvis (horizontally), rotated so the dancer faces +z."""
    theta = facing(positions)
    centred = positions - positions[:, :1] * np.array([1.0, 0.0, 1.0])
    return np.einsum("tij,tkj->tki", rotation_y(-theta), centred)


def _angle(a, b, c) -> np.ndarray:
    """Interior angle at b (degrees)."""
    u, v = a - b, c - b
    cos = (u * v).sum(-1) / (np.linalg.norm(u, axis=-1) * np.linalg.norm(v, axis=-1) + 1e-9)
    return np.degrees(np.arccos(np.clip(cos, -1, 1)))


GEOMETRIC_NAMES = []
for side in ("L", "R"):
    GEOMETRIC_NAMES += [f"{side}_hand_forward", f"{side}_hand_above_head", f"{side}_hand_above_shoulder",
                        f"{side}_hand_out_sideways", f"{side}_elbow_bent", f"{side}_knee_bent",
                        f"{side}_foot_raised", f"{side}_foot_forward", f"{side}_foot_back",
                        f"{side}_foot_out_sideways", f"{side}_hand_fast", f"{side}_foot_fast"]
GEOMETRIC_NAMES += ["hands_apart", "hands_close", "feet_apart", "feet_crossed", "lean_forward",
                    "lean_back", "root_travelling", "root_turning"]


def geometric_relations(positions: np.ndarray, fps: int = FPS) -> np.ndarray:
    """[T-1, 32] booleans (as float) per frame."""
    body = body_frame(positions)[1:]
    world = positions
    scale = np.median(np.linalg.norm(world[:, J["L_elbow"]] - world[:, J["L_shoulder"]], axis=-1))
    speed = np.linalg.norm(np.diff(world, axis=0), axis=-1) * fps     # [T-1, 21] m/s
    rel = []
    for side, other in (("L", "R"), ("R", "L")):
        hand, shoulder = body[:, J[f"{side}_hand"]], body[:, J[f"{side}_shoulder"]]
        elbow = body[:, J[f"{side}_elbow"]]
        hip, knee, ankle = body[:, J[f"{side}_hip"]], body[:, J[f"{side}_knee"]], body[:, J[f"{side}_ankle"]]
        toe, other_ankle = body[:, J[f"{side}_toe"]], body[:, J[f"{other}_ankle"]]
        rel += [hand[:, 2] > body[:, J["spine"], 2] + 0.8 * scale,
                hand[:, 1] > body[:, J["head"], 1],
                hand[:, 1] > shoulder[:, 1],
                np.abs(hand[:, 0] - body[:, J["spine"], 0]) > 1.5 * scale,
                _angle(shoulder, elbow, hand) < 120.0,
                _angle(hip, knee, ankle) < 150.0,
                ankle[:, 1] > other_ankle[:, 1] + 0.3 * scale,
                toe[:, 2] > 0.8 * scale,
                toe[:, 2] < -0.5 * scale,
                np.abs(ankle[:, 0]) > 1.0 * scale,
                speed[:, J[f"{side}_hand"]] > 1.5,
                speed[:, J[f"{side}_ankle"]] > 1.0]
    hands = np.linalg.norm(body[:, J["L_hand"]] - body[:, J["R_hand"]], axis=-1)
    feet = np.linalg.norm(body[:, J["L_ankle"]] - body[:, J["R_ankle"]], axis=-1)
    lean = body[:, J["spine"], 2]
    theta = np.unwrap(facing(world))
    root_speed = np.linalg.norm(np.diff(world[:, 0, [0, 2]], axis=0), axis=-1) * fps
    rel += [hands > 3.0 * scale, hands < 1.0 * scale, feet > 1.5 * scale,
            body[:, J["L_ankle"], 0] < body[:, J["R_ankle"], 0],  # left foot right of the right
            lean > 0.15 * scale, lean < -0.05 * scale, root_speed > 0.5,
            np.abs(np.diff(theta)) * fps > np.pi / 2]
    return np.stack(rel, -1).astype(np.float64)


def geometric_features(positions: np.ndarray, fps: int = FPS) -> np.ndarray:
    return geometric_relations(positions, fps).mean(0)


def _zscore(features: np.ndarray, reference: np.ndarray, weights: np.ndarray | None = None):
    """Both sets z-scored with the reference's (weighted) mean/std, dropping dimensions that are
    constant in the reference (e.g. a relation real dancers never show): dividing by their ~0 std
    would let one such dimension dominate the distance."""
    mean = np.average(reference, axis=0, weights=weights)
    std = np.sqrt(np.average((reference - mean) ** 2, axis=0, weights=weights))
    keep = std > 1e-6
    return (features[:, keep] - mean[keep]) / std[keep], (reference[:, keep] - mean[keep]) / std[keep]


def frechet_distance(features: np.ndarray, reference: np.ndarray,
                     weights: np.ndarray | None = None) -> float:
    """FID between two feature sets [N, D], both z-scored with the reference's mean/std;
    `weights` [N_ref] (optional) weigh the reference clips (see `style_matched_weights`)."""
    a, b = _zscore(features, reference, weights)
    mu_a, mu_b = a.mean(0), np.average(b, axis=0, weights=weights)
    cov_a, cov_b = np.cov(a, rowvar=False), np.cov(b, rowvar=False, aweights=weights)
    with warnings.catch_warnings():  # few clips in many dims: singular products are expected
        warnings.simplefilter("ignore")
        root = np.real(linalg.sqrtm(cov_a @ cov_b))
    value = float(((mu_a - mu_b) ** 2).sum() + np.trace(cov_a + cov_b - 2 * root))
    return max(value, 0.0)


def style_matched_weights(reference_styles: np.ndarray, danced_styles: np.ndarray) -> np.ndarray:
    """Weights [N_ref] that give the reference clips (style weights [N_ref, S], one-hot for real
    dances) the style mix of the clips danced ([N, S], each clip's mean style weights).

    A real dance of one style is far from a reference of all four (docs/motion-matching.md, "A
    style-matched FID"), so against the plain reference FID measures the style mix as much as the
    dance; reweighted, it asks whether the dance looks like real dances of the styles it dances."""
    reference_styles = np.asarray(reference_styles, np.float64)
    mix = np.asarray(danced_styles, np.float64).mean(0)
    share = reference_styles.mean(0)
    ratio = np.divide(mix, share, out=np.zeros_like(mix), where=share > 0)
    return reference_styles @ ratio


def diversity(features: np.ndarray, reference: np.ndarray) -> float:
    """Mean pairwise Euclidean distance between clips, in the reference's z-scored units."""
    z, _ = _zscore(features, reference)
    if len(z) < 2:
        return float("nan")
    d = np.linalg.norm(z[:, None] - z[None], axis=-1)
    return float(d[np.triu_indices(len(z), 1)].mean())


def motion_beats(positions: np.ndarray, fps: int = FPS) -> np.ndarray:
    """Frames of local minima of the smoothed mean joint speed (Bailando)."""
    envelope = np.linalg.norm(np.diff(positions, axis=0), axis=-1).mean(1)
    envelope = gaussian_filter1d(envelope, 5.0 * fps / 60.0)
    return argrelextrema(envelope, np.less)[0] + 1


def beat_align_score(positions: np.ndarray, music_beats_s: np.ndarray, fps: int = FPS) -> float:
    """Bailando BAS: mean over music beats of exp(-d^2 / 2 sigma^2), d to the nearest motion beat."""
    beats = motion_beats(positions, fps)
    frames = np.asarray(music_beats_s) * fps
    frames = frames[(frames >= 0) & (frames < len(positions))]
    if len(beats) == 0 or len(frames) == 0:
        return 0.0
    sigma = 3.0 * fps / 60.0
    d = np.abs(frames[:, None] - beats[None]).min(1)
    return float(np.exp(-d ** 2 / (2 * sigma ** 2)).mean())


def half_beat_shift(beats_s: np.ndarray) -> np.ndarray:
    """The control: music beats moved by half of the local beat period."""
    beats_s = np.asarray(beats_s, float)
    periods = np.diff(beats_s)
    return beats_s[:-1] + 0.5 * periods


def pfc(positions: np.ndarray) -> float:
    """EDGE's physical foot contact score (lower is better)."""
    root_v = np.diff(positions[:, 0], axis=0)
    root_a = np.diff(root_v, axis=0)
    root_a[:, 1] = np.maximum(root_a[:, 1], 0.0)
    root_a = np.linalg.norm(root_a, axis=-1)
    root_a = root_a / (root_a.max() + 1e-12)
    foot = positions[:, [J["L_ankle"], J["L_toe"], J["R_ankle"], J["R_toe"]]][:, :, [0, 2]]
    speed = np.linalg.norm(np.diff(foot, axis=0), axis=-1)[1:]
    left, right = speed[:, :2].min(1), speed[:, 2:].min(1)
    return float((left * right * root_a).mean() * 1e4)


def foot_skating_ratio(positions: np.ndarray, fps: int = FPS, contact_height: float = 0.10,
                       slide_speed: float = 0.3) -> float:
    """Of the frames where a foot (lowest of heel/toe) is within `contact_height` of the floor,
    the fraction where it moves horizontally faster than `slide_speed` m/s."""
    contact, sliding = 0, 0
    for heel, toe in ((J["L_heel"], J["L_toe"]), (J["R_heel"], J["R_toe"])):
        low = np.minimum(positions[1:, heel, 1], positions[1:, toe, 1]) < contact_height
        speed = np.minimum(*(np.linalg.norm(np.diff(positions[:, j, [0, 2]], axis=0), axis=-1)
                             for j in (heel, toe))) * fps
        contact += int(low.sum())
        sliding += int((low & (speed > slide_speed)).sum())
    return sliding / contact if contact else float("nan")


def bone_length_error(positions: np.ndarray, parents, lengths) -> float:
    """Mean relative deviation of the 20 link lengths from the skeleton's fixed lengths."""
    links = positions[:, 1:] - positions[:, np.asarray(parents[1:])]
    return float((np.abs(np.linalg.norm(links, axis=-1) - lengths) / lengths).mean())


def mean_joint_speed(positions: np.ndarray, fps: int = FPS) -> np.ndarray:
    """[T-1] mean over joints of |velocity| in m/s."""
    return np.linalg.norm(np.diff(positions, axis=0), axis=-1).mean(1) * fps


def limb_speed(positions: np.ndarray, fps: int = FPS) -> float:
    """Mean speed of the joints relative to the pelvis, m/s: how much the body moves, apart from
    travelling the floor (mean_joint_speed mixes the two). NaN for fewer than two frames."""
    if len(positions) < 2:
        return float("nan")
    relative = positions[:, 1:] - positions[:, :1]
    return float(np.linalg.norm(np.diff(relative, axis=0), axis=-1).mean() * fps)


def hand_speed(positions: np.ndarray, fps: int = FPS) -> float:
    """Mean speed of the two hands relative to the pelvis, m/s (NaN for fewer than two frames)."""
    if len(positions) < 2:
        return float("nan")
    hands = positions[:, [J["L_hand"], J["R_hand"]]] - positions[:, :1]
    return float(np.linalg.norm(np.diff(hands, axis=0), axis=-1).mean() * fps)


def feet_off_floor(positions: np.ndarray, height: float = 0.15) -> float:
    """Fraction of frames with both feet (each its lowest of ankle, heel, toe) more than `height`
    m up: a real dancer always has a foot near the floor; a hovering one does not."""
    left = positions[:, [J["L_ankle"], J["L_heel"], J["L_toe"]], 1].min(1)
    right = positions[:, [J["R_ankle"], J["R_heel"], J["R_toe"]], 1].min(1)
    return float(((left > height) & (right > height)).mean()) if len(positions) else float("nan")


def peak_acceleration(positions: np.ndarray, fps: int = FPS, percentile: float = 99.9) -> float:
    """The 99.9th percentile of joint acceleration magnitudes, m/s^2: pops at clip joins show here
    (NaN for fewer than three frames)."""
    if len(positions) < 3:
        return float("nan")
    acceleration = np.linalg.norm(np.diff(positions, 2, axis=0), axis=-1) * fps ** 2
    return float(np.percentile(acceleration, percentile))


def freeze_rate(positions: np.ndarray, fps: int = FPS, window_s: float = 2.0,
                threshold: float = 0.01) -> float:
    """Fraction of 2 s windows whose mean joint speed is below 1 cm/s."""
    speed = mean_joint_speed(positions, fps)
    width = int(window_s * fps)
    n = len(speed) // width
    if n == 0:
        return float("nan")
    return float((speed[:n * width].reshape(n, width).mean(1) < threshold).mean())


def dominant_period_beats(positions: np.ndarray, beat_period_s: float, fps: int = FPS) -> float:
    """Listen to Dance's check: lag of the highest autocorrelation peak of the body-frame joint
    motion (0.5..8 beats), in beats. Real ballroom: ~2 (cha-cha, rumba), 3 (waltz), 6 (tango)."""
    body = body_frame(positions).reshape(len(positions), -1)
    signal = body - body.mean(0)
    n = len(signal)
    spectrum = np.fft.rfft(signal, n=2 * n, axis=0)
    acf = np.fft.irfft(np.abs(spectrum) ** 2, axis=0)[:n].sum(1)
    acf = acf / (acf[0] + 1e-12)
    lo, hi = int(0.5 * beat_period_s * fps), min(n - 1, int(8 * beat_period_s * fps))
    if hi <= lo + 2:
        return float("nan")
    segment = acf[lo:hi]
    peaks = argrelextrema(segment, np.greater)[0]
    if len(peaks) == 0:
        return float("nan")
    best = peaks[np.argmax(segment[peaks])] + lo
    return float(best / fps / beat_period_s)


def clips(positions: np.ndarray, seconds: float = 20.0, fps: int = FPS) -> list[np.ndarray]:
    """Non-overlapping clips (the last partial clip is dropped unless it is the only one)."""
    width = int(seconds * fps)
    out = [positions[i:i + width] for i in range(0, len(positions) - width + 1, width)]
    return out or [positions]
