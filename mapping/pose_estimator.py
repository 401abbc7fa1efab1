"""The learned odometry-error estimator of ``--pose corrected`` (ANS's pose estimator, REFERENCE section 6).

Input: 4 x V x V, the current egocentric patch (obstacle, explored) and the previous one warped into the
current frame by the motion the odometry reports (``warp_previous``). Where the odometry is right the two
agree; the network reads the misalignment (and, from the shape of the overlap, what kind of motion it
was) and predicts the residual: true motion minus sensed motion, (forward m, left m, yaw rad) in the
previous frame. Architecture as ANS: convolutions 4 -> 64 (k 4, s 2), 64 -> 32 (k 4, s 2), 32 -> 16
(k 3, s 1), a fully connected layer (``fc_dim``, dropout 0.5) and three heads 1024 -> 128 -> 1. Targets are
scaled by ``target_scale`` (cm, cm, 0.1 deg by default) so the three heads see numbers of order one.

``ans-debit train pose`` (``ans_debit.training.pose``) trains it on trajectories of the simulated robot
in training apartments under the actuation and sensor noise of the run (``env.odometry``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn


@dataclass(frozen=True)
class PoseEstimatorConfig:
    vision_range_cells: int = 64
    """V: the patches' side (cells)."""
    resolution_m: float = 0.05
    """Their cell side (metres)."""
    fc_dim: int = 1024
    target_scale: tuple[float, float, float] = (0.01, 0.01, math.radians(0.1))
    """Units of the three outputs: forward (m), left (m), yaw (rad)."""

    def check(self) -> PoseEstimatorConfig:
        if self.vision_range_cells < 16:
            raise ValueError("vision_range_cells must be at least 16")
        if len(self.target_scale) != 3 or min(self.target_scale) <= 0:
            raise ValueError("target_scale must be three positive numbers")
        return self


def warp_previous(prev: np.ndarray, motion: tuple[float, float, float], res: float) -> np.ndarray:
    """The previous patch (C, V, V) seen from the current pose, where ``motion`` (forward, left, yaw) took the
    agent from the previous pose to the current one: every current cell takes the previous cell its centre
    falls in (0 outside the previous patch)."""
    C, V, _ = prev.shape
    f, left, dyaw = motion
    i, j = np.mgrid[0:V, 0:V]
    fc = (V - 1 - i + 0.5) * res  # current frame: forward, right
    rc = (j - V // 2 + 0.5) * res
    # the current pose in the previous frame is (f, left, dyaw); a point (fc, rc) of the current frame:
    s, c = math.sin(dyaw), math.cos(dyaw)
    # current (forward, left) axes turned by dyaw (left positive) inside the previous frame
    lc = -rc
    fp = f + c * fc - s * lc
    lp = left + s * fc + c * lc
    rp = -lp
    pi = V - 1 - np.floor(fp / res).astype(np.int64)
    pj = V // 2 + np.floor(rp / res).astype(np.int64)
    ok = (pi >= 0) & (pi < V) & (pj >= 0) & (pj < V)
    out = np.zeros_like(prev)
    out[:, ok] = prev[:, pi[ok], pj[ok]]
    return out


class PoseEstimator(nn.Module):
    def __init__(self, config: PoseEstimatorConfig = PoseEstimatorConfig()):
        super().__init__()
        self.config = config.check()
        V = self.config.vision_range_cells
        self.convs = nn.Sequential(
            nn.Conv2d(4, 64, 4, 2),
            nn.ReLU(inplace=True),
            nn.Conv2d(64, 32, 4, 2),
            nn.ReLU(inplace=True),
            nn.Conv2d(32, 16, 3, 1),
            nn.ReLU(inplace=True),
        )
        n = (((V - 4) // 2 + 1 - 4) // 2 + 1 - 2) ** 2 * 16
        self.fc = nn.Sequential(nn.Linear(n, self.config.fc_dim), nn.ReLU(inplace=True), nn.Dropout(0.5))
        self.heads = nn.ModuleList(
            nn.Sequential(nn.Linear(self.config.fc_dim, 128), nn.ReLU(inplace=True), nn.Linear(128, 1))
            for _ in range(3)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, 4, V, V) -> (B, 3) residuals in units of ``target_scale``."""
        y = self.fc(self.convs(x).flatten(1))
        return torch.cat([h(y) for h in self.heads], 1)

    @torch.no_grad()
    def residual(self, prev: np.ndarray, cur: np.ndarray, sensed: tuple[float, float, float]) -> tuple[float, ...]:
        """The predicted (forward m, left m, yaw rad) to add to the sensed motion ``sensed``; ``prev`` and
        ``cur`` are (2, V, V) patches."""
        x = np.concatenate([cur, warp_previous(prev, sensed, self.config.resolution_m)])[None]
        out = self(torch.from_numpy(x.astype(np.float32)))[0].numpy().astype(float)
        return tuple(float(o * s) for o, s in zip(out, self.config.target_scale))
