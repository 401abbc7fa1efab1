"""A training-free goal detector by feature matching (the idea of Mod-IIN, Krantz et al. 2023), built from
OpenCV parts, with the RPEV interface: (observation, goal image[, observation depth]) -> t, R, v.

1. Keypoints and descriptors in both images, enlarged ``upsample`` times first (``detector``: ORB by
   default, SIFT as the option), nearest-two-neighbour matching with Lowe's ratio test (``ratio``).
2. Geometric verification with RANSAC (``geometry``):
   - ``essential``: the essential matrix of the matches in normalised coordinates (each image with its own
     intrinsics) and its decomposition (``cv2.recoverPose``) give R and the direction of t; the metric scale
     comes from the depth sensor: the inliers triangulated with a unit baseline, against their measured
     depth (median ratio). Without depth the translation keeps ``prior_distance_m``.
   - ``pnp``: the inliers' 3-D points from the observation's depth, and their goal pixels, by PnP + RANSAC.
3. v: the fraction of the goal image's 16-pixel patches that hold a verified match, mapped to the visible
   fraction by ``v = clip(a * fraction + b, 0, 1)``; (a, b) are fitted on train pairs (``calibrate``).

Sensors: the observation RGB, the goal image and, for metric translation, the observation depth (the eval
table marks it as a predictor that sees depth). Conventions as ``perception.types.RPEV``: t is the goal
camera's centre in the observation camera (x right, y down, z forward), R maps goal-camera vectors to
observation-camera vectors.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import cv2
import numpy as np


@dataclass(frozen=True)
class MatchingConfig:
    """The matching goal detector (``--perception matching``)."""

    detector: str = "orb"
    """orb or sift. ORB was chosen by measurement: on the 1,000 val pairs it is as accurate as SIFT (pose
    accuracy 18.4 / 27.9% against 18.4 / 26.4%), recalls more goals at T = 0.5 (0.29 against 0.21) and is
    2.3 times faster (``docs/goal-detectors.md``)."""
    upsample: int = 3
    """Images are enlarged this many times before detection (112-pixel views hold few keypoints otherwise)."""
    ratio: float = 0.8
    """Lowe's ratio test: keep a match whose best distance is below ratio x the second best."""
    geometry: str = "pnp"
    """pnp (the observation's depth gives 3-D points; needs depth) or essential (R and t's direction from the
    essential matrix, scale from depth; degenerate when the views share their centre)."""
    ransac_px: float = 2.0
    """RANSAC inlier threshold (pixels)."""
    min_inliers: int = 8
    """Fewer verified matches than this: the goal is not seen (v = 0)."""
    v_scale: float = 3.112
    """a in v = clip(a * patch_fraction + b, 0, 1): fitted by ``calibrate`` on the 300 train pairs of
    ``ans_debit.training.predictors.train_pairs()`` (6 training apartments, seed 0) for the default detector."""
    v_offset: float = 0.170
    """b, likewise."""
    prior_distance_m: float = 2.0
    """|t| when no depth gives the scale (metres)."""
    patch_px: int = 16
    centre_matches: int = 5
    """The object point (``MatchResult.object_t``) is the median of this many verified matches nearest the
    goal image's centre, among those within a quarter of its width of it."""


class MatchResult(NamedTuple):
    t: np.ndarray
    R: np.ndarray
    v: float
    inliers: int
    patch_fraction: float
    object_t: np.ndarray | None = None
    """With depth: the median 3-D point (observation camera) of the verified matches nearest the goal
    image's centre (``centre_matches``), what an Instance-ImageNav goal camera was aimed at."""


NOT_SEEN = (np.zeros(3), np.eye(3))


def intrinsics(width: int, height: int, hfov_deg: float) -> np.ndarray:
    f = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
    return np.array([[f, 0.0, width / 2.0], [0.0, f, height / 2.0], [0.0, 0.0, 1.0]])


class FeatureMatcher:
    def __init__(self, config: MatchingConfig = MatchingConfig(), hfov_deg: float = 90.0):
        self.config = config
        self.hfov_deg = hfov_deg
        if config.detector == "sift":
            self._det, norm = cv2.SIFT_create(), cv2.NORM_L2
        elif config.detector == "orb":
            self._det, norm = cv2.ORB_create(nfeatures=1000), cv2.NORM_HAMMING
        else:
            raise ValueError(f"unknown detector '{config.detector}'; choose sift or orb")
        if config.geometry not in ("essential", "pnp"):
            raise ValueError(f"unknown geometry '{config.geometry}'; choose essential or pnp")
        self._bf = cv2.BFMatcher(norm)
        self._goal = None

    def features(self, rgb: np.ndarray):
        gray = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY)
        u = self.config.upsample
        if u > 1:
            gray = cv2.resize(gray, None, fx=u, fy=u, interpolation=cv2.INTER_CUBIC)
        kp, des = self._det.detectAndCompute(gray, None)
        # pixel coordinates of the original image (centres at +0.5)
        pts = (np.array([k.pt for k in kp], np.float64).reshape(-1, 2) + 0.5) / u
        return pts, des

    def set_goal(self, goal_rgb: np.ndarray, goal_hfov_deg: float | None = None) -> None:
        """Compute the goal image's features once (they are reused for every observation)."""
        self._goal = (self.features(goal_rgb), goal_rgb.shape[:2], goal_hfov_deg or self.hfov_deg)

    def __call__(self, obs_rgb: np.ndarray, depth: np.ndarray | None = None) -> MatchResult:
        cfg = self.config
        (gpts, gdes), (gh, gw), ghfov = self._goal
        opts, odes = self.features(obs_rgb)
        if gdes is None or odes is None or len(gpts) < 2 or len(opts) < 2:
            return MatchResult(*NOT_SEEN, 0.0, 0, 0.0)
        good = [
            m[0]
            for m in self._bf.knnMatch(odes, gdes, k=2)
            if len(m) == 2 and m[0].distance < cfg.ratio * m[1].distance
        ]
        if len(good) < cfg.min_inliers:
            return MatchResult(*NOT_SEEN, 0.0, 0, 0.0)
        po = opts[[m.queryIdx for m in good]]
        pg = gpts[[m.trainIdx for m in good]]
        H, W = obs_rgb.shape[:2]
        Ko, Kg = intrinsics(W, H, self.hfov_deg), intrinsics(gw, gh, ghfov)
        try:
            if cfg.geometry == "pnp" and depth is not None:
                pose = self._pnp(po, pg, depth, Ko, Kg)
            else:
                pose = self._essential(po, pg, depth, Ko, Kg)
        except cv2.error:  # a degenerate configuration (collinear or repeated points)
            pose = None
        if pose is None:
            return MatchResult(*NOT_SEEN, 0.0, 0, 0.0)
        t, R, inl = pose
        if int(inl.sum()) < cfg.min_inliers:
            return MatchResult(*NOT_SEEN, 0.0, int(inl.sum()), 0.0)
        p = cfg.patch_px
        cells = {(int(y // p), int(x // p)) for x, y in pg[inl]}
        frac = len(cells) / max((gh // p) * (gw // p), 1)
        v = float(np.clip(cfg.v_scale * frac + cfg.v_offset, 0.0, 1.0))
        obj = self._centre_point(po[inl], pg[inl], depth, Ko, (gw, gh)) if depth is not None else None
        return MatchResult(t, R, v, int(inl.sum()), frac, obj)

    def _centre_point(self, po, pg, depth, Ko, goal_wh) -> np.ndarray | None:
        """The observation-camera 3-D point of what the goal image shows at its centre: the median of the
        ``centre_matches`` verified matches nearest it (within a quarter of the image's width), back-projected
        with the observation's depth; None when none is near or none has depth."""
        gw, gh = goal_wh
        r = np.hypot(pg[:, 0] - gw / 2.0, pg[:, 1] - gh / 2.0)
        H, W = depth.shape
        d = depth[np.clip(po[:, 1].astype(int), 0, H - 1), np.clip(po[:, 0].astype(int), 0, W - 1)].astype(float)
        sel = np.nonzero((r <= gw / 4.0) & (d > 0))[0]
        if not len(sel):
            return None
        sel = sel[np.argsort(r[sel], kind="stable")[: self.config.centre_matches]]
        rays = np.linalg.inv(Ko) @ np.vstack([po[sel].T, np.ones(len(sel))])
        return np.median(rays * d[sel], axis=1)

    def _essential(self, po, pg, depth, Ko, Kg):
        cfg = self.config
        no = cv2.undistortPoints(po.reshape(-1, 1, 2), Ko, None).reshape(-1, 2)
        ng = cv2.undistortPoints(pg.reshape(-1, 1, 2), Kg, None).reshape(-1, 2)
        thr = cfg.ransac_px / Ko[0, 0]
        E, mask = cv2.findEssentialMat(no, ng, np.eye(3), method=cv2.RANSAC, prob=0.999, threshold=thr)
        if E is None or E.shape[0] < 3 or E.shape[1] != 3:
            return None
        E = E[:3]  # several solutions come stacked: take the best
        _, R, t, mask2 = cv2.recoverPose(E, no, ng, np.eye(3), mask=mask)
        inl = mask2.reshape(-1) > 0
        t = t.reshape(3)
        scale = cfg.prior_distance_m
        if depth is not None and inl.sum() >= 2:
            P1 = np.hstack([np.eye(3), np.zeros((3, 1))])
            P2 = np.hstack([R, t[:, None]])
            X = cv2.triangulatePoints(P1, P2, no[inl].T, ng[inl].T)
            z_unit = X[2] / X[3]
            px = po[inl]
            H, W = depth.shape
            d = depth[np.clip(px[:, 1].astype(int), 0, H - 1), np.clip(px[:, 0].astype(int), 0, W - 1)].astype(float)
            ok = (d > 0) & (z_unit > 1e-6)
            if ok.any():
                scale = float(np.median(d[ok] / z_unit[ok]))
        # X_goal = R X_obs + t: the goal camera's centre in the observation camera is -R^T t
        return -R.T @ (t * scale), R.T, inl

    def _pnp(self, po, pg, depth, Ko, Kg):
        cfg = self.config
        H, W = depth.shape
        d = depth[np.clip(po[:, 1].astype(int), 0, H - 1), np.clip(po[:, 0].astype(int), 0, W - 1)].astype(float)
        ok = d > 0
        if ok.sum() < 4:
            return None
        rays = np.linalg.inv(Ko) @ np.vstack([po[ok].T, np.ones(ok.sum())])
        X = (rays * d[ok]).T
        found, rvec, tvec, idx = cv2.solvePnPRansac(
            X, pg[ok], Kg, None, reprojectionError=cfg.ransac_px, iterationsCount=1000, confidence=0.999
        )
        if not found or idx is None:
            return None
        Rp, _ = cv2.Rodrigues(rvec)
        inl = np.zeros(len(po), bool)
        inl[np.nonzero(ok)[0][idx.reshape(-1)]] = True
        return -Rp.T @ tvec.reshape(3), Rp.T, inl


def calibrate(fractions: np.ndarray, v_true: np.ndarray) -> tuple[float, float]:
    """Least squares (a, b) of v* ~ a * patch_fraction + b over the pairs with matches (others predict 0)."""
    f = np.asarray(fractions, float)
    v = np.asarray(v_true, float)
    sel = f > 0
    if sel.sum() < 2 or np.ptp(f[sel]) == 0:
        return 1.0, 0.0
    a, b = np.polyfit(f[sel], v[sel], 1)
    return float(a), float(b)
