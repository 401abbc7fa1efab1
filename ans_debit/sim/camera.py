"""The agent's camera settings (a light module: configs import it without loading the renderer)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class CameraConfig:
    """A pinhole camera mounted on the agent."""

    width_px: int = 112
    """Image width (pixels)."""
    height_px: int = 112
    """Image height (pixels)."""
    hfov_deg: float = 90.0
    """Horizontal field of view (degrees); pixels are square."""
    height_m: float = 1.25
    """Height of the optical centre above the floor (metres)."""
    pitch_deg: float = 0.0
    """Pitch (degrees, > 0 looks up)."""
