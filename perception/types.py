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
