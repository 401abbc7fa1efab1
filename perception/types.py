"""The perception interface shared by the DEBiT encoder and its oracle twin."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class RPEV(NamedTuple):
    """Relative pose and visibility of the goal, as DEBiT's RPEV head predicts them.

    ``t`` (3,): the goal camera's centre in the current camera frame (OpenCV axes: x right, y down,
    z forward; metres). ``R`` (3, 3): goal-camera vectors to current-camera vectors. ``v``: visibility,
    the fraction of the goal image's patches visible in the current view (about [0, 1])."""

    t: np.ndarray
    R: np.ndarray
    v: float
    object_t: np.ndarray | None = None
    """Where a detector can tell (feature matching with depth): the 3-D point (current camera frame) of what
    the goal image shows at its centre, the goal object of Instance-ImageNav; None otherwise."""
