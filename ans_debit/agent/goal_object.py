"""Where the goal object is, for Instance-ImageNav: from one sighting of the goal camera to a point on the map.

An Instance-ImageNav goal image shows a piece of furniture, seen by a camera of its own field of view and
height, pitched at the object, 1-2.5 m away from it. Success is STOP within 1 m of the object's footprint,
so the goal camera's position (what ImageNav seeks) is the wrong target: it stands up to 2.5 m from the
object. A goal detector's (t, R) still gives what the object estimate needs: the goal camera's centre (t)
and its optical axis (R's third column), which passes through the object the camera was aimed at.

Estimators (``agent.instance.object``):

- ``camera``: the goal camera's position, as for ImageNav (the ablation's baseline);
- ``axis`` (default): the first mapped obstacle cell along the goal camera's optical axis, from the
  camera's centre out to where the axis meets the floor (from the camera's pitch, R, and its height, from
  the episode's goal-camera spec or else from t's vertical component), at most ``max_range_m``; where the
  map holds no obstacle along that stretch (not mapped yet), the point where the axis meets the floor, or
  ``max_range_m`` along it. The map changes as the agent explores, so the agent re-casts every sighting on
  the current map when it plans (``ObjectSighting.on_map``);
- ``keypoints`` (Mod-IIN's way; detectors that see depth, ``--perception matching``): the 3-D point of
  the verified matches nearest the goal image's centre (``perception.types.RPEV.object_t``), on the floor
  plane; a sighting without it falls back to ``axis``;
- ``gt`` (oracle): the true footprint of the goal object (``ans_debit.sim.privileged``); the upper bound of the
  ablation. It replaces only the estimate: the switch still waits for the detector.

All points are in the episode frame (``mapping.frames``); t and R follow ``perception.types.RPEV`` (the
goal camera in the agent's camera, OpenCV axes: x right, y down, z forward). The agent's own camera is
level (pitch 0) when it acts on a sighting.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from mapping.frames import GridSpec, Pose2D, agent_to_frame

OBJECT_ESTIMATORS = ("axis", "keypoints", "camera", "gt")


class ObjectSighting(NamedTuple):
    """One sighting's goal camera, on the floor plane of the episode frame: its centre (x, z), the unit
    direction (dx, dz) of its optical axis, and how far along it the axis can meet the object (``reach_m``:
    where it meets the floor, capped); ``point``: the object's floor-plane point where the detector measured
    it (``keypoints``), else None."""

    x: float
    z: float
    dx: float
    dz: float
    reach_m: float
    point: tuple[float, float] | None = None

    def on_map(self, obstacle: np.ndarray, spec: GridSpec, start_m: float = 0.15) -> tuple[float, float, bool]:
        """The object point of this sighting on a map: the first cell along the axis from ``start_m`` to
        ``reach_m`` whose obstacle value is above 0.5 (its centre), and True; or the axis's end, and False.
        Cells outside the map count as free."""
        step = spec.resolution_m / 2.0
        s = np.arange(start_m, max(self.reach_m, start_m) + 1e-9, step)
        if len(s):
            r, c = spec.world_to_cell(self.x + s * self.dx, self.z + s * self.dz)
            inside = (r >= 0) & (r < spec.rows) & (c >= 0) & (c < spec.cols)
            hit = np.zeros(len(s), bool)
            hit[inside] = obstacle[r[inside], c[inside]] > 0.5
            if hit.any():
                k = int(np.argmax(hit))
                x, z = spec.cell_to_world(int(r[k]), int(c[k]))
                return float(x), float(z), True
        return self.x + self.reach_m * self.dx, self.z + self.reach_m * self.dz, False


def sighting_from_rpev(
    pose: Pose2D,
    t: np.ndarray,
    R: np.ndarray,
    agent_camera_height_m: float,
    goal_camera_height_m: float | None = None,
    max_range_m: float = 3.0,
    object_t: np.ndarray | None = None,
) -> ObjectSighting:
    """The goal camera's floor-plane centre and optical axis from a prediction (t, R) made by an agent at
    ``pose`` with a level camera ``agent_camera_height_m`` above the floor. The goal camera's height is the
    episode's when given, else the agent camera's height minus t's downward component. An axis pitched
    at or above the horizon reaches ``max_range_m``; a vertical one reaches nowhere (0). ``object_t``: the
    object's point in the agent's camera where the detector measured it (kept as ``point``)."""
    t = np.asarray(t, float).reshape(3)
    d = np.asarray(R, float).reshape(3, 3) @ np.array([0.0, 0.0, 1.0])  # optical axis, agent camera frame
    x, z = agent_to_frame(pose, float(t[2]), float(t[0]))
    point = None if object_t is None else agent_to_frame(pose, float(object_t[2]), float(object_t[0]))
    hx, hz = agent_to_frame(pose, float(d[2]), float(d[0]))
    dx, dz = hx - pose.x, hz - pose.z
    n = math.hypot(dx, dz)
    if n < 1e-6:  # looking straight down (or up): the object is under the camera
        return ObjectSighting(x, z, 0.0, 0.0, 0.0, point)
    h = float(goal_camera_height_m) if goal_camera_height_m is not None else agent_camera_height_m - float(t[1])
    down = float(d[1]) / n  # tan of the pitch below the horizon
    reach = max_range_m if down <= 1e-6 or h <= 0 else min(max_range_m, h / down)
    return ObjectSighting(x, z, dx / n, dz / n, float(reach), point)


def footprint_point(mask: np.ndarray, spec: GridSpec, near: tuple[float, float]) -> tuple[float, float] | None:
    """The cell of a footprint mask nearest to ``near`` (episode frame), or None for an empty mask."""
    cells = np.argwhere(mask)
    if not len(cells):
        return None
    x, z = spec.cell_to_world(cells[:, 0], cells[:, 1])
    k = int(np.argmin((x - near[0]) ** 2 + (z - near[1]) ** 2))
    return float(x[k]), float(z[k])
