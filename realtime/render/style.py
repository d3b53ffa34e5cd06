"""The look of the stage, in one place, so a show can be re-themed without touching shaders."""
from __future__ import annotations

from dataclasses import dataclass

Color = tuple[float, float, float]


@dataclass(frozen=True)
class RenderStyle:
    """Colours (linear 0..1 RGB), sizes and the beat-pulse response of the renderer."""

    sky_top: Color = (0.010, 0.012, 0.030)
    sky_horizon: Color = (0.060, 0.045, 0.120)
    floor_color: Color = (0.018, 0.018, 0.035)
    grid_color: Color = (0.10, 0.28, 0.45)
    spot_color: Color = (0.070, 0.060, 0.120)
    accent_color: Color = (1.00, 0.35, 0.75)        # beat ring and sky lift
    left_color: Color = (0.10, 0.85, 1.00)          # L_ limbs: cyan
    right_color: Color = (1.00, 0.25, 0.60)         # R_ limbs: magenta
    center_color: Color = (0.82, 0.78, 1.00)        # trunk and girdles: pale lavender
    joint_color: Color = (1.00, 0.95, 0.70)
    limb_radius: float = 0.035                      # metres
    joint_radius: float = 0.045
    head_radius: float = 0.10
    edge_shade: float = 0.45                        # tube rim brightness relative to its centre
    glow_px: float = 10.0                           # halo width at rest, pixels at 720 lines
    glow_strength: float = 0.35
    reflection: float = 0.18                        # opacity of the dancer's mirror image in the floor
    grid_cell: float = 0.5                          # metres
    grid_major: int = 4                             # cells per major line
    grid_line_px: float = 1.2
    grid_radius: float = 4.0                        # metres around the dancer where the grid is bright
    fog_distance: float = 12.0                      # metres where the floor is half in haze
    pulse_decay_s: float = 0.25                     # e-folding time of the beat pulse
    pulse_glow: float = 1.5                         # halo widening at full pulse (x glow_px)
    pulse_flash: float = 0.2                       # limb flash towards white at full pulse
    ring_speed: float = 3.0                         # metres per second the beat ring expands

    def __post_init__(self) -> None:
        for name in ("limb_radius", "joint_radius", "head_radius", "glow_px", "grid_cell",
                     "grid_line_px", "grid_radius", "fog_distance", "pulse_decay_s", "ring_speed"):
            if not getattr(self, name) > 0:
                raise ValueError(f"RenderStyle.{name} must be > 0, got {getattr(self, name)!r}")
        if not 0.0 <= self.reflection <= 1.0:
            raise ValueError(f"RenderStyle.reflection must be in 0..1, got {self.reflection!r}")
        if self.grid_major < 1:
            raise ValueError(f"RenderStyle.grid_major must be >= 1, got {self.grid_major!r}")
