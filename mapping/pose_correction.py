"""Pose correction (``--pose corrected``): the odometry reading corrected against what the agent sees.

The estimate is integrated step by step: the odometry's motion since the last step (its reading then and
now, ``relative_motion``), plus the residual that the **learned odometry-error estimator** predicts from the
previous and the current patch (``mapping.pose_estimator``, ANS's pose estimator; ``estimator``), is applied
to the last corrected pose (the prior), and the prior is then refined by **correlative matching** of the
current egocentric patch against the global map built so far (before the patch is registered): every
candidate pose on a grid of offsets around the prior (``search_m`` / ``step_m`` in x and z, ``search_deg`` /
``step_deg`` in yaw) places the patch's cells in the map, and scores

    sum over the patch's obstacle cells of the (blurred) map obstacle value
    - free_weight * sum over its free cells (explored, not obstacle) of the map obstacle value
    - prior_weight * (dx^2 + dz^2) / step_m^2 + (dyaw / step_deg)^2) / 2

and the best candidate is the new estimate. Too little structure (fewer than ``min_obstacle_cells``
obstacle cells in the patch, or fewer than ``min_map_cells`` around the agent in the map) keeps the prior.
The matcher needs only the patch and the map: it works with every mapper (the learned one included) and
sees nothing of the scene. Drift still accumulates where the map is wrong, but the map and the pose stay
consistent with each other, which is what the planner needs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .frames import Pose2D, wrap_angle
from .global_map import GlobalMap
from .projection import EgoMap


@dataclass(frozen=True)
class CorrectionConfig:
    """The learned odometry-error estimator and the correlative matcher (module docstring)."""

    estimator: bool = True
    """Add the learned estimator's residual to the odometry's motion (``mapping.pose_estimator``)..."""
    estimator_checkpoint: str | None = None
    """...of this checkpoint (a .safetensors with its .json, or a ``train pose`` run); None: the shipped one."""
    estimator_sha256: str | None = None
    """Recorded by the runner: the content hash of the estimator's checkpoint (and of its JSON)."""
    threads: int = 1
    """torch threads of the estimator (0: torch's default; one keeps episodes bit-identical whatever
    ``--workers`` is, as for the mapper and the encoder)."""
    matching: bool = True
    """Refine the result by correlative matching against the map."""

    search_m: float = 0.05
    """Translation offsets up to this either way (metres)..."""
    step_m: float = 0.025
    """...in steps of this."""
    search_deg: float = 1.0
    """Yaw offsets up to this either way (degrees)..."""
    step_deg: float = 0.25
    """...in steps of this."""
    free_weight: float = 0.5
    """Weight of free patch cells that land on map obstacles."""
    prior_weight: float = 2.0
    """Pull towards the odometry prior (in matched cells per step of offset, squared)."""
    blur_cells: int = 1
    """The map's obstacle channel is blurred with a (2 b + 1)-cell box before matching (0: none)."""
    min_obstacle_cells: int = 20
    """Fewer obstacle cells in the patch: keep the prior."""
    min_map_cells: int = 50
    """Fewer mapped obstacle cells within the patch's reach: keep the prior."""
    max_free_cells: int = 600
    """Free cells used (an even subsample of them)."""


def relative_motion(a: Pose2D, b: Pose2D) -> tuple[float, float, float]:
    """The motion from pose ``a`` to pose ``b`` in ``a``'s frame: (forward m, left m, yaw rad)."""
    dx, dz = b.x - a.x, b.z - a.z
    s, c = math.sin(a.yaw), math.cos(a.yaw)
    return -s * dx - c * dz, -c * dx + s * dz, float(wrap_angle(b.yaw - a.yaw))


def compose(p: Pose2D, motion: tuple[float, float, float]) -> Pose2D:
    """Pose ``p`` moved by (forward, left, yaw) in its own frame."""
    f, left, dyaw = motion
    s, c = math.sin(p.yaw), math.cos(p.yaw)
    return Pose2D(p.x - s * f - c * left, p.z - c * f + s * left, float(wrap_angle(p.yaw + dyaw)))


def patch_points(ego: EgoMap, res_ego: float) -> tuple[np.ndarray, np.ndarray]:
    """Agent-frame (forward, right) metres of the centres of the obstacle cells and of the free cells."""
    V = ego.obstacle.shape[0]
    obst = ego.obstacle > 0.5
    free = (ego.explored > 0.5) & ~obst

    def pts(mask):
        r, c = np.nonzero(mask)
        return np.stack([(V - 1 - r + 0.5) * res_ego, (c - V // 2 + 0.5) * res_ego], 1)

    return pts(obst), pts(free)


def match(
    gmap: GlobalMap, ego: EgoMap, prior: Pose2D, res_ego: float, config: CorrectionConfig = CorrectionConfig()
) -> tuple[Pose2D, dict]:
    """The best pose around ``prior`` (module docstring) and what decided it: ``{"matched": bool,
    "offset": (dx, dz, dyaw_deg), "gain": score(best) - score(prior)}``."""
    obst, free = patch_points(ego, res_ego)
    keep = {"matched": False, "offset": (0.0, 0.0, 0.0), "gain": 0.0}
    if len(obst) < config.min_obstacle_cells:
        return prior, keep
    if len(free) > config.max_free_cells:
        free = free[np.linspace(0, len(free) - 1, config.max_free_cells).astype(int)]
    spec = gmap.spec
    res = spec.resolution_m
    reach = int(math.ceil((ego.obstacle.shape[0] * res_ego * 1.12 + config.search_m) / res)) + 2
    pr, pc = spec.world_to_cell(prior.x, prior.z)
    r0, c0 = pr - reach, pc - reach
    size = 2 * reach + 1
    win = np.zeros((size, size), np.float32)
    sr0, sc0 = max(r0, 0), max(c0, 0)
    sr1, sc1 = min(r0 + size, spec.rows), min(c0 + size, spec.cols)
    if sr0 < sr1 and sc0 < sc1:
        win[sr0 - r0 : sr1 - r0, sc0 - c0 : sc1 - c0] = gmap.obstacle[sr0:sr1, sc0:sc1]
    if int((win > 0.5).sum()) < config.min_map_cells:
        return prior, keep
    hard = win
    if config.blur_cells > 0:
        k = 2 * config.blur_cells + 1
        win = np.maximum(win, cv2.blur(win, (k, k)))
    nt = int(round(config.search_m / config.step_m))
    ny = int(round(config.search_deg / config.step_deg))
    offs = np.arange(-nt, nt + 1) * config.step_m
    yaws = np.radians(np.arange(-ny, ny + 1) * config.step_deg)
    tx, tz = [a.ravel() for a in np.meshgrid(offs, offs, indexing="ij")]
    ox, oz = spec.origin_x + c0 * res, spec.origin_z + r0 * res  # the window's corner in the world

    def lookup(pts: np.ndarray, grid: np.ndarray) -> np.ndarray:
        """(yaws, translations) sums of ``grid`` at ``pts`` placed by every candidate."""
        th = prior.yaw + yaws[:, None]  # (Y, 1)
        s, c = np.sin(th), np.cos(th)
        f, r = pts[:, 0][None, :], pts[:, 1][None, :]
        wx = prior.x - s * f + c * r  # (Y, N)
        wz = prior.z - c * f - s * r
        col = np.floor((wx[:, None, :] + tx[None, :, None] - ox) / res).astype(np.int64)
        row = np.floor((wz[:, None, :] + tz[None, :, None] - oz) / res).astype(np.int64)
        ok = (row >= 0) & (row < size) & (col >= 0) & (col < size)
        vals = np.where(ok, grid[np.clip(row, 0, size - 1), np.clip(col, 0, size - 1)], 0.0)
        return vals.sum(-1)

    score = lookup(obst, win) - config.free_weight * (lookup(free, hard) if len(free) else 0.0)
    pen = (
        config.prior_weight
        * 0.5
        * (
            (tx[None, :] ** 2 + tz[None, :] ** 2) / config.step_m**2
            + (np.degrees(yaws)[:, None] / config.step_deg) ** 2
        )
    )
    total = score - pen
    k = int(np.argmax(total))
    yi, ti = divmod(k, total.shape[1])
    zero = (ny, int(np.nonzero((tx == 0) & (tz == 0))[0][0]))
    best = Pose2D(prior.x + float(tx[ti]), prior.z + float(tz[ti]), float(wrap_angle(prior.yaw + yaws[yi])))
    gain = float(total[yi, ti] - total[zero])
    return best, {
        "matched": True,
        "offset": (float(tx[ti]), float(tz[ti]), float(np.degrees(yaws[yi]))),
        "gain": gain,
    }


_ESTIMATORS: dict = {}


def pose_estimator_model(path: str | None):
    """The learned estimator of a checkpoint (None: the shipped one), loaded once per process."""
    from .checkpoints import WEIGHTS, load_model, resolve
    from .pose_estimator import PoseEstimator, PoseEstimatorConfig

    key = str(resolve(path, WEIGHTS / "pose-estimator.safetensors").resolve())
    if key not in _ESTIMATORS:
        _ESTIMATORS.clear()
        _ESTIMATORS[key] = load_model(Path(key), "pose", PoseEstimatorConfig, PoseEstimator)
    return _ESTIMATORS[key]


class CorrectedPose:
    """The ``corrected`` pose source. ``__call__(obs)`` gives the prior: the last estimate moved by the
    odometry's motion since the last step. ``correct(prior, ego, gmap, res_ego)`` adds the learned
    estimator's residual to that motion (from the previous and the current patch), refines the result by
    matching the patch against the map, and keeps it for the next step."""

    def __init__(self, config: CorrectionConfig = CorrectionConfig()):
        self.config = config
        self.model = pose_estimator_model(config.estimator_checkpoint) if config.estimator else None
        self.reading: Pose2D | None = None
        self.estimate: Pose2D | None = None
        self.base: Pose2D | None = None
        self.sensed: tuple[float, float, float] | None = None
        self.prev_ego: EgoMap | None = None
        self.last = {"matched": False, "offset": (0.0, 0.0, 0.0), "gain": 0.0, "residual": (0.0, 0.0, 0.0)}

    def __call__(self, obs: dict) -> Pose2D:
        p = obs["pose"]
        reading = Pose2D(float(p[0]), float(p[1]), float(p[2]))
        self.base = self.estimate
        if self.estimate is None:
            prior, self.sensed = reading, None
        else:
            self.sensed = relative_motion(self.reading, reading)
            prior = compose(self.estimate, self.sensed)
        self.reading, self.estimate = reading, prior
        return prior

    def hold(self) -> None:
        """A step without a patch (the camera tilted): the prior stands, and the next step's estimator has no
        previous patch to compare with."""
        self.prev_ego = None

    def correct(self, prior: Pose2D, ego: EgoMap, gmap: GlobalMap, res_ego: float) -> Pose2D:
        residual = (0.0, 0.0, 0.0)
        if self.model is not None and self.prev_ego is not None and self.sensed is not None:
            if ego.obstacle.shape[0] != self.model.config.vision_range_cells:
                raise ValueError(
                    f"the pose estimator reads {self.model.config.vision_range_cells}-cell patches, the mapper gives "
                    f"{ego.obstacle.shape[0]}"
                )
            prev = np.stack([self.prev_ego.obstacle, self.prev_ego.explored])
            cur = np.stack([ego.obstacle, ego.explored])
            residual = self.model.residual(prev, cur, self.sensed)
            prior = compose(self.base, tuple(s + r for s, r in zip(self.sensed, residual)))
        self.prev_ego = ego
        best, info = match(gmap, ego, prior, res_ego, self.config) if self.config.matching else (prior, dict(self.last))
        self.last = {**info, "residual": residual}
        self.estimate = best
        return best
