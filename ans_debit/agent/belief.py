"""The goal belief of the evidence rule (``agent.switch.rule=evidence``): where on the map the goal is,
from every step's prediction, not from the first one that crosses the threshold.

The belief is a layer over the global map's cells (``GridSpec``; it grows with the map). Each step:

- a *sighting* (a prediction with v >= T, the user's threshold keeping its meaning) adds v times a
  Gaussian bump where the prediction places the goal camera, of standard deviation ``sigma_m +
  sigma_per_m * range`` (the pose error grows with the predicted range);
- a *look* removes evidence: every cell the agent sees this step (the mapper's own explored patch,
  registered like the map) and that is not within two standard deviations of this step's sighting is
  multiplied by ``1 - miss * (1 - min(v / T, 1))``: looking at a place and finding nothing there fades it,
  a near-sighting fades it less;
- a *rejected* place (the look before STOP did not confirm it) is cleared within ``reject_radius_m`` and
  kept at zero for the rest of the episode.

The agent seeks the belief's peak once it reaches ``level`` (``evidence_level * T``) and falls back to
exploring when the peak drops below ``release`` times that level (``ans_debit.agent.goal_switch``).
"""

from __future__ import annotations

import math

import numpy as np

from mapping.frames import GridSpec


class GoalBelief:
    """Evidence per map cell (``spec``); ``mass`` (rows, cols) float32, ``rejected`` (rows, cols) bool."""

    def __init__(self, spec: GridSpec):
        self.spec = spec
        self.mass = np.zeros((spec.rows, spec.cols), np.float32)
        self.rejected = np.zeros((spec.rows, spec.cols), bool)
        self.rejected_points: list[tuple[float, float]] = []

    def grow(self, top: int, left: int, spec: GridSpec) -> None:
        """Follow the map's growth: ``top`` / ``left`` cells added before, the rest after, to ``spec``."""
        bottom, right = spec.rows - self.spec.rows - top, spec.cols - self.spec.cols - left
        self.mass = np.pad(self.mass, ((top, bottom), (left, right)))
        self.rejected = np.pad(self.rejected, ((top, bottom), (left, right)))
        self.spec = spec

    def _window(self, x: float, z: float, radius_m: float):
        s = self.spec
        r, c = s.world_to_cell(x, z)
        k = int(math.ceil(radius_m / s.resolution_m))
        r0, r1, c0, c1 = max(r - k, 0), min(r + k + 1, s.rows), max(c - k, 0), min(c + k + 1, s.cols)
        if r0 >= r1 or c0 >= c1:
            return None
        zz = s.origin_z + (np.arange(r0, r1) + 0.5) * s.resolution_m
        xx = s.origin_x + (np.arange(c0, c1) + 0.5) * s.resolution_m
        d2 = (zz[:, None] - z) ** 2 + (xx[None, :] - x) ** 2
        return (slice(r0, r1), slice(c0, c1)), d2

    def add(self, x: float, z: float, weight: float, sigma_m: float) -> None:
        """A sighting: ``weight`` times a Gaussian of ``sigma_m`` at episode-frame (x, z), within 3 sigma."""
        w = self._window(x, z, 3.0 * sigma_m)
        if w is None:
            return
        win, d2 = w
        bump = (weight * np.exp(-0.5 * d2 / sigma_m**2)).astype(np.float32)
        bump[(d2 > 9.0 * sigma_m**2) | self.rejected[win]] = 0.0
        self.mass[win] += bump

    def look(self, seen: np.ndarray, factor: float, keep: tuple[float, float, float] | None = None) -> None:
        """Multiply the cells ``seen`` (rows, cols bool) by ``factor``, except within ``keep`` = (x, z,
        radius_m) (this step's own sighting)."""
        if factor >= 1.0 or not seen.any():
            return
        mask = seen.copy()
        if keep is not None:
            w = self._window(keep[0], keep[1], keep[2])
            if w is not None:
                win, d2 = w
                mask[win] &= d2 > keep[2] ** 2
        self.mass[mask] *= np.float32(max(factor, 0.0))

    def clear(self, x: float, z: float, radius_m: float) -> None:
        """Zero the evidence within ``radius_m`` of (x, z), without rejecting the place for good."""
        w = self._window(x, z, radius_m)
        if w is None:
            return
        win, d2 = w
        self.mass[win][d2 <= radius_m**2] = 0.0

    def reject(self, x: float, z: float, radius_m: float) -> None:
        """Clear a place for good (``radius_m`` around (x, z))."""
        w = self._window(x, z, radius_m)
        self.rejected_points.append((float(x), float(z)))
        if w is None:
            return
        win, d2 = w
        inside = d2 <= radius_m**2
        self.rejected[win] |= inside
        self.mass[win][inside] = 0.0

    def peak(self) -> tuple[float, tuple[float, float] | None]:
        """(value, episode-frame (x, z) of the cell centre) of the belief's maximum; (0, None) when empty."""
        k = int(np.argmax(self.mass))
        v = float(self.mass.flat[k])
        if v <= 0.0:
            return 0.0, None
        r, c = divmod(k, self.spec.cols)
        s = self.spec
        return v, (s.origin_x + (c + 0.5) * s.resolution_m, s.origin_z + (r + 0.5) * s.resolution_m)
