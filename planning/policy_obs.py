"""The learned global policy's observation and action, shared by the navigator's plug-in (``planning.learned``)
and the map-level environment it is trained in (``ans_debit.sim.explore_env``, whose docstring describes them):
the 8 map channels of a local and a global window around the agent with its heading, and the long-term goal of
an action in [-1, 1]^2."""

from __future__ import annotations

import math

import numpy as np


def pooled_window(data: np.ndarray, centre: tuple[int, int], cells: int, factor: int) -> np.ndarray:
    """``(C, cells, cells)``: the map channels ``data`` in a window of ``cells * factor`` map cells centred on
    ``centre`` (row, col), max-pooled by ``factor``; zero outside the map."""
    C, H, W = data.shape
    side = cells * factor
    r0, c0 = centre[0] - side // 2, centre[1] - side // 2
    out = np.zeros((C, side, side), np.float32)
    sr0, sr1 = max(r0, 0), min(r0 + side, H)
    sc0, sc1 = max(c0, 0), min(c0 + side, W)
    if sr0 < sr1 and sc0 < sc1:
        out[:, sr0 - r0 : sr1 - r0, sc0 - c0 : sc1 - c0] = data[:, sr0:sr1, sc0:sc1]
    if factor > 1:
        out = out.reshape(C, cells, factor, cells, factor).max(axis=(2, 4))
    return out


def policy_observation(gmap, pose, cells: int = 64, local_res_m: float = 0.10, global_res_m: float = 0.40) -> dict:
    """ANS's global-policy input (module docstring) from a navigator's map (``mapping.global_map.GlobalMap``)
    and its pose belief (``Pose2D``).

    The obstacle channel is kept to the explored cells: a map built from the sensors (the environment's, the
    depth projection's, the learned mapper's) has its obstacles inside what it explored already, but the oracle
    mapper (``agent.mapper gt``) writes the scene's whole true obstacle map, unseen rooms included, which the
    policy never saw in training and which would tell it the floor plan of what is left to explore."""
    res = gmap.spec.resolution_m
    data = gmap.data.copy()
    data[0] *= data[1] > 0
    centre = gmap.spec.world_to_cell(pose.x, pose.z)
    local = pooled_window(data, centre, cells, max(int(round(local_res_m / res)), 1))
    glob = pooled_window(data, centre, cells, max(int(round(global_res_m / res)), 1))
    return {
        "map": np.concatenate([local, glob]).astype(np.float32),
        "heading": np.array([math.sin(pose.yaw), math.cos(pose.yaw)], np.float32),
    }


def goal_cell(action, agent_cell: tuple[int, int], spec, goal_range_m: float) -> tuple[int, int]:
    """The long-term goal of an action in [-1, 1]^2 (clipped): (row, col) offsets of ``action * goal_range_m``
    from the agent, kept inside the map."""
    a = np.clip(np.asarray(action, float).reshape(2), -1.0, 1.0)
    n = goal_range_m / spec.resolution_m
    r = int(np.clip(round(agent_cell[0] + a[0] * n), 0, spec.rows - 1))
    c = int(np.clip(round(agent_cell[1] + a[1] * n), 0, spec.cols - 1))
    return r, c
