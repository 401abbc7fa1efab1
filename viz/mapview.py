"""The map as the recording shows it: a fixed palette of cell classes (and in words), a crop on the region in use.

Pure numpy and OpenCV, no rerun: the recorder draws with these, and the tests check them directly.

Cell classes (``CLASSES``, one byte a cell): unknown, free (explored, not an obstacle), obstacle, visited
(cells the agent's footprint covered) and frontier (free cells next to unknown ones, where exploration
goes next). The recorder logs class ids with a static annotation context of these colours, so hovering
a cell names its class and the colours hold for the whole recording.
"""

from __future__ import annotations

import numpy as np

CLASSES = ("unknown", "free", "obstacle", "visited", "frontier")

PALETTE: dict[str, tuple[int, int, int]] = {
    # cell classes, in CLASSES order
    "unknown": (96, 100, 112),
    "free": (236, 234, 222),
    "obstacle": (24, 26, 38),
    "visited": (126, 176, 255),
    "frontier": (226, 60, 226),
    # drawn over the map
    "trajectory": (245, 120, 100),
    "agent": (200, 0, 0),
    "path": (0, 190, 240),
    "long_term_goal": (255, 150, 0),
    "goal": (20, 170, 60),
    "goal_estimate": (250, 215, 0),
    "rejected": (140, 70, 20),
    "rejected_expired": (180, 150, 120),
    "believed_path": (40, 90, 230),
    "goal_object": (0, 100, 0),
}
"""RGB of every map class and overlay. The agent's map and the true map use the same colours."""

LEGEND = (
    "**map colours**: unknown grey, free cream, obstacle black, visited blue, frontier magenta; "
    "trajectory light red, agent dark red, planned path cyan, long-term goal orange, goal estimate yellow (the "
    "evidence rule's goal belief yellow iso-lines at a quarter, half and three quarters of its peak, rejected "
    "places brown, light brown once `agent.switch.reject_for_steps` has passed), true goal green "
    "(Instance-ImageNav: the goal camera; the goal object's true footprint a dark green outline, the object "
    "estimate yellow); on the true map the believed path is blue"
)
"""The palette in words, for the recording's episode panel."""

LUT = np.array([PALETTE[c] for c in CLASSES], np.uint8)


def map_classes(explored: np.ndarray, obstacle: np.ndarray, visited: np.ndarray, frontier=None) -> np.ndarray:
    """Class ids (uint8) of a map from its channels (probabilities or 0/1, > 0.5 counts): later classes win,
    so an obstacle is never drawn as free and the visited cells show over both."""
    img = np.zeros(explored.shape, np.uint8)
    img[explored > 0.5] = 1
    img[obstacle > 0.5] = 2
    img[visited > 0.5] = 3
    if frontier is not None:
        img[(frontier > 0.5) & (img == 1)] = 4
    return img


def colorize(classes: np.ndarray) -> np.ndarray:
    """RGB (H, W, 3) of class ids, PALETTE colours."""
    if classes.size and int(classes.max()) >= len(CLASSES):
        raise ValueError(f"map class {int(classes.max())} is not one of {len(CLASSES)} classes")
    return LUT[classes]


BELIEF_CELLS = 2
"""Map cells a side of the grid the goal belief's iso-lines are traced on (``belief_contours``)."""
BELIEF_LEVELS = (0.25, 0.5, 0.75)
"""The belief's iso-lines, as shares of its peak."""


def belief_contours(
    mass: np.ndarray, peak: float, levels=BELIEF_LEVELS, cells: int = BELIEF_CELLS
) -> list[tuple[float, np.ndarray]]:
    """Iso-lines of a goal belief ``mass`` (H, W) on the map grid: for each level, the outlines of the regions
    where the belief, max-pooled over ``cells`` x ``cells`` blocks, is at least ``level * peak``, as
    ``(level, (N, 2) float32 points)`` closed polylines of image (x, y) in cell units (a cell's centre at
    +0.5, the map image's own convention) through the centres of the region's border blocks (half a block
    inside its edge); a region one block wide is outlined by its blocks' bounds. ``peak`` is the
    belief's maximum over the whole map (the crop may not hold it); none at or below 0."""
    import cv2

    if peak <= 0 or mass.size == 0:
        return []
    h, w = mass.shape
    H, W = -(-h // cells), -(-w // cells)
    pad = np.zeros((H * cells, W * cells), np.float32)
    pad[:h, :w] = mass
    coarse = pad.reshape(H, cells, W, cells).max(axis=(1, 3)) / peak
    out = []
    for level in levels:
        mask = (coarse >= level).astype(np.uint8)
        if not mask.any():
            continue
        contours, _ = cv2.findContours(mask, cv2.RETR_LIST, cv2.CHAIN_APPROX_SIMPLE)
        for c in contours:
            xy = (c[:, 0, :].astype(np.float32) + 0.5) * cells
            if len(xy) < 3:  # a block or a one-block-wide run: its outline, not a point or a segment
                lo, hi = xy.min(0) - cells / 2, xy.max(0) + cells / 2
                xy = np.array([lo, [hi[0], lo[1]], hi, [lo[0], hi[1]]], np.float32)
            out.append((float(level), np.vstack([xy, xy[:1]])))
    return out


def crop_window(
    known: np.ndarray,
    points: list[tuple[float, float]],
    margin: int,
    min_side: int,
    snap: int,
) -> tuple[int, int, int, int]:
    """The part of a map worth showing: the bounding box of the ``known`` cells and of ``points`` ((row,
    col) of the agent, its goals, ...), widened by ``margin`` cells, at least ``min_side`` cells a side
    (centred on the box), its edges snapped outwards to multiples of ``snap`` so that it changes only
    when the region in use grows by a step, and clipped to the map. Returns (r0, r1, c0, c1), half-open."""
    h, w = known.shape
    rows, cols = np.nonzero(known)
    rs = [float(r) for r, _ in points] + ([float(rows.min()), float(rows.max())] if rows.size else [])
    cs = [float(c) for _, c in points] + ([float(cols.min()), float(cols.max())] if cols.size else [])
    if not rs:
        rs, cs = [h / 2], [w / 2]

    def span(lo, hi, n):
        lo, hi = lo - margin, hi + 1 + margin
        if hi - lo < min_side:
            mid = (lo + hi) / 2
            lo, hi = mid - min_side / 2, mid + min_side / 2
        lo = int(np.floor(lo / snap) * snap)
        hi = int(np.ceil(hi / snap) * snap)
        if hi - lo >= n:
            return 0, n
        if lo < 0:  # keep the side: shift into the map rather than shrink at its edge
            lo, hi = 0, hi - lo
        if hi > n:
            lo, hi = lo - (hi - n), n
        return max(lo, 0), min(hi, n)

    r0, r1 = span(min(rs), max(rs), h)
    c0, c1 = span(min(cs), max(cs), w)
    return r0, r1, c0, c1
