"""The evaluator's side of a run: the tracker of an episode's localisation and mapping (a shadow map at the
true pose; nothing of it reaches the agent), the Instance-ImageNav object error, and the run's summary
(summary.json / summary.md: the paper's metrics with intervals, switch and STOP rates, localisation)."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..base.configtools import to_dict
from ..base.rundir import atomic_write_text, dumps, finite_or_none
from .config import RunConfig
from .metrics import summarize

FALSE_SWITCH_VISIBILITY = 0.02
"""A switch is false when the true visibility v* at the switch step is below this (less than one of
DEBiT's 49 patches visible): the goal was not actually in view."""


DRIFT_EVERY = 100
"""Pose errors are recorded every this many steps (``Tracker``)."""

FRAME_EVERY = 5
"""The agent's egocentric patch is scored against the true occupancy every this many steps (``Tracker``)."""


class Tracker:
    """The evaluator's view of an episode's localisation and mapping (nothing of it reaches the agent):

    - every ``DRIFT_EVERY`` steps, the position (m) and heading (deg) error of the agent's pose estimate
      and of the raw odometry reading against the true pose (``pose_error_m`` / ``_deg``,
      ``odometry_error_m`` / ``_deg``: lists, entry k at step 100 (k + 1));
    - a shadow map: the depth projection registered at the true pose (what the agent truly saw); at the end
      ``map_obstacle_iou`` = IoU of the agent's obstacle cells (within its explored area, dilated by a cell)
      and the scene's true obstacles within the shadow's explored area (dilated by a cell), and the
      explored areas of the agent's map and of the shadow (m^2) and their difference;
    - every ``FRAME_EVERY`` steps with the camera level, the agent's egocentric patch (what its mapper made of
      that frame) against the ``visible`` label of the frame (``sim.occupancy_labels``: the true occupancy
      of what the camera sees): ``frame_obstacle_iou`` and ``frame_explored_iou``, means over the scored
      frames whose union is not empty (``frames_scored``), as ``eval mapper`` scores frames."""

    def __init__(self, cfg: RunConfig):
        from mapping.global_map import GlobalMap

        self.cfg = cfg
        # what the agent truly saw: the depth projection at the true pose, merged by maximum whatever the
        # agent's own fusion rule
        self.shadow = GlobalMap.centred(replace(cfg.agent.map, fusion="max"))
        self.truth = None
        self.errors: dict[str, list] = {
            k: [] for k in ("pose_error_m", "pose_error_deg", "odometry_error_m", "odometry_error_deg")
        }
        self.steps, self.label = 0, None
        self.frame_iou: dict[str, list] = {"obstacle": [], "explored": []}

    def before_act(self, env, obs) -> None:
        from mapping.projection import project_depth

        from ..sim.occupancy_labels import occupancy_label

        self.label = None
        if self.steps % FRAME_EVERY == 0 and getattr(env, "pitch_deg", 0.0) == 0.0:
            cam = self.cfg.env.camera
            self.label = occupancy_label(
                env.grid, obs["depth"], env.camera_to_world(), cam.hfov_deg, "visible", self.cfg.agent.projection
            )
        self.steps += 1
        self.truth = env.episode_frame_pose()
        self.reading = obs["pose"]
        cam = self.cfg.env.camera
        pitch = math.radians(cam.pitch_deg)  # as the depth mapper: the navigator does not tilt its camera
        ego = project_depth(obs["depth"], cam.hfov_deg, cam.height_m, self.cfg.agent.projection, pitch)
        self.shadow.grow_to_hold(self.truth, self.cfg.agent.map)
        self.shadow.register(ego, self.truth, self.cfg.agent.projection.resolution_m)

    def after_act(self, agent, step: int) -> None:
        ego = getattr(agent, "last_ego", None)
        if self.label is not None and ego is not None and getattr(agent, "pitch_deg", 0.0) == 0.0:
            for name, pred, true in (
                ("obstacle", ego.obstacle > 0.5, self.label.obstacle > 0.5),
                ("explored", ego.explored > 0.5, self.label.explored > 0.5),
            ):
                union = int((pred | true).sum())
                if union:
                    self.frame_iou[name].append(float((pred & true).sum() / union))
        if (step + 1) % DRIFT_EVERY or agent.last_pose is None:
            return
        t = self.truth
        for key, (x, z, yaw) in (("pose", agent.last_pose), ("odometry", self.reading)):
            self.errors[f"{key}_error_m"].append(round(math.hypot(float(x) - t.x, float(z) - t.z), 4))
            dyaw = math.degrees(math.remainder(float(yaw) - t.yaw, 2 * math.pi))
            self.errors[f"{key}_error_deg"].append(round(abs(dyaw), 3))

    def seen_on(self, spec) -> np.ndarray:
        """(rows, cols) bool over ``spec``: the cells the agent truly saw (the shadow map's explored area)."""
        rows, cols = np.mgrid[0 : spec.rows, 0 : spec.cols]
        x, z = spec.cell_to_world(rows, cols)
        r, c = self.shadow.spec.world_to_cell(x, z)
        ok = self.shadow.spec.in_bounds(r, c)
        seen = np.zeros(spec.shape, bool)
        seen[ok] = self.shadow.explored[r[ok], c[ok]] > 0.5
        return seen

    def record(self, env, agent) -> dict:
        import cv2

        from ..sim.privileged import EnvPrivileged

        gmap = agent.map
        spec, res = gmap.spec, gmap.spec.resolution_m
        seen = self.seen_on(spec)
        k = np.ones((3, 3), np.uint8)
        true_obst = (EnvPrivileged(env).obstacle_map(spec) > 0.5) & (cv2.dilate(seen.astype(np.uint8), k) > 0)
        explored = gmap.explored > 0.5
        pred = (gmap.obstacle > 0.5) & (cv2.dilate(explored.astype(np.uint8), k) > 0)
        union = int((pred | true_obst).sum())
        area = res * res
        fo, fe = self.frame_iou["obstacle"], self.frame_iou["explored"]
        return {
            **self.errors,
            "frames_scored": len(fe),
            "frame_obstacle_iou": round(float(np.mean(fo)), 4) if fo else None,
            "frame_explored_iou": round(float(np.mean(fe)), 4) if fe else None,
            "map_obstacle_iou": float((pred & true_obst).sum() / union) if union else None,
            "explored_area_m2": round(float(explored.sum() * area), 3),
            "true_explored_area_m2": round(float((self.shadow.explored > 0.5).sum() * area), 3),
        }


def _object_error(env, agent) -> float | None:
    """Instance-ImageNav, the evaluator's view: how far the agent's goal estimate at the episode's end lies
    from the goal object's true footprint (metres); None for ImageNav or without an estimate."""
    from mapping.frames import Pose2D

    from ..sim.motion import from_episode_frame

    fused = getattr(agent, "fused", None)
    if fused is None or not hasattr(env, "goal_object_footprint"):
        return None
    wx, wz, _ = from_episode_frame(env.start_pose, Pose2D(float(fused[0]), float(fused[1]), 0.0))
    cells = np.argwhere(env.goal_object_footprint())
    if not len(cells):
        return None
    x, z = env.grid.spec.cell_to_world(cells[:, 0], cells[:, 1])
    return float(np.sqrt((x - wx) ** 2 + (z - wz) ** 2).min())


# ---------------------------------------------------------------------------------- a run
def summarize_run(records: list[dict], cfg: RunConfig) -> dict:
    """The summary over ``records`` (episode order), JSON-ready: null where a value does not exist."""
    records = sorted(records, key=lambda r: r["index"])
    s = summarize(records)
    switched = [r for r in records if r.get("switch_step") is not None]
    s["switched_fraction"] = len(switched) / len(records) if records else None
    s["mean_switch_step"] = float(np.mean([r["switch_step"] for r in switched])) if switched else None
    fs = [r["false_switch"] for r in switched if r.get("false_switch") is not None]
    s["false_switch_rate"] = float(np.mean(fs)) if fs else None
    # STOP called farther than the success distance, over all episodes (a wrong STOP ends the episode)
    ws = [bool(r["wrong_stop"]) for r in records if r.get("wrong_stop") is not None]
    s["wrong_stop_rate"] = float(np.mean(ws)) if ws else None
    s.update(localisation_summary(records))
    s["config"] = to_dict(cfg)
    return finite_or_none(s)


def localisation_summary(records: list[dict]) -> dict:
    """Drift (mean error at step 100, over the episodes that lasted that long; m and deg) of the agent's pose
    and of raw odometry, and the mean map figures (``Tracker``)."""
    out: dict = {}
    for key in ("pose_error_m", "pose_error_deg", "odometry_error_m", "odometry_error_deg"):
        v = [r[key][0] for r in records if r.get(key)]
        out[f"{key.replace('_error', '_drift')}_per_100"] = float(np.mean(v)) if v else None
    out["drift_episodes"] = sum(1 for r in records if r.get("pose_error_m"))
    iou = [r["map_obstacle_iou"] for r in records if r.get("map_obstacle_iou") is not None]
    out["map_obstacle_iou"] = float(np.mean(iou)) if iou else None
    err = [
        r["explored_area_m2"] - r["true_explored_area_m2"]
        for r in records
        if r.get("explored_area_m2") is not None and r.get("true_explored_area_m2") is not None
    ]
    for ch in ("obstacle", "explored"):  # per frame, over every scored frame of the run
        pairs = [(r[f"frame_{ch}_iou"], r["frames_scored"]) for r in records if r.get(f"frame_{ch}_iou") is not None]
        n = sum(k for _, k in pairs)
        out[f"frame_{ch}_iou"] = float(sum(v * k for v, k in pairs) / n) if n else None
    out["explored_area_error_m2"] = float(np.mean(err)) if err else None
    out["explored_area_abs_error_m2"] = float(np.mean(np.abs(err))) if err else None
    return out


def write_summary(out_dir: Path, records: list[dict], cfg: RunConfig) -> dict:
    summary = summarize_run(records, cfg)
    atomic_write_text(out_dir / "summary.json", dumps(summary, indent=2) + "\n")
    atomic_write_text(out_dir / "summary.md", summary_markdown(summary))
    return summary


def _fmt(s: dict, k: str) -> str:
    v, ci = s.get(k), s.get(f"{k}_ci95")
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    lo, hi = ci if ci else (None, None)
    if lo is None or hi is None:
        return f"{v:.3f}"
    return f"{v:.3f} [{lo:.3f}, {hi:.3f}]"


def _num(v, fmt: str) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, fmt)


def summary_markdown(summary: dict) -> str:
    rows = [("all", summary)] + list(summary.get("by_difficulty", {}).items())
    lines = ["| subset | episodes | SR | SPL | soft-SPL | DTG (m) |", "|---|---|---|---|---|---|"]
    for name, s in rows:
        lines.append(
            f"| {name} | {s['episodes']} | {_fmt(s, 'success_rate')} | {_fmt(s, 'spl')} | "
            f"{_fmt(s, 'soft_spl')} | {_fmt(s, 'distance_to_goal')} |"
        )
    cfg = summary.get("config", {})
    a, e = cfg.get("agent", {}), cfg.get("episodes", {})
    where = e.get("file") or f"split {e.get('split')}"
    head = (
        f"# Run summary\n\nagent {a.get('kind')}, mapper {a.get('mapper')}, pose {a.get('pose')}, perception "
        f"{a.get('perception')}, T = {a.get('switch', {}).get('threshold')}, {e.get('task')} {where}, "
        f"{e.get('count')} of {e.get('set_size')} episodes, seed {cfg.get('seed')}\n\n"
        "Means with 95% intervals (Wilson for SR, bootstrap for the others).\n\n"
    )
    tail = (
        f"\nswitched in {_num(summary.get('switched_fraction'), '.3f')} of the episodes, mean switch step "
        f"{_num(summary.get('mean_switch_step'), '.1f')}, false-switch rate "
        f"{_num(summary.get('false_switch_rate'), '.3f')}, wrong-STOP rate "
        f"{_num(summary.get('wrong_stop_rate'), '.3f')}\n"
    )
    return head + "\n".join(lines) + "\n" + tail
