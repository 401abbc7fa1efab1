"""Image degradations of a real camera, applied to rendered training frames (``train mapper --image-noise``):
the renders are sharp, exactly exposed, white-balanced and lossless; a robot's camera is none of these.

``degrade(rgb, rng, strength)`` applies, each with probability ``strength`` and a size drawn up to its limit:

- defocus or motion blur: a Gaussian of sigma up to 1.2 px, or a horizontal box of up to 5 px;
- exposure: a gain of 2^U(-1, 0.6) and a gamma of U(0.75, 1.35) (dim and washed-out frames);
- white balance: per-channel gains within +-15%;
- sensor noise: Gaussian, sigma up to 6 grey levels;
- compression: JPEG at quality 35-90.

All randomness comes from ``rng``, so a frame degraded with the same generator state is the same frame.
"""

from __future__ import annotations

import cv2
import numpy as np


def degrade(rgb: np.ndarray, rng: np.random.Generator, strength: float) -> np.ndarray:
    """A degraded copy of ``rgb`` ((H, W, 3) uint8; module docstring). ``strength`` 0 returns it unchanged."""
    if strength <= 0:
        return rgb
    img = rgb.astype(np.float32) / 255.0
    if rng.random() < strength:
        if rng.random() < 0.7:
            img = cv2.GaussianBlur(img, (0, 0), float(rng.uniform(0.3, 1.2)))
        else:
            k = int(rng.integers(2, 6))
            img = cv2.blur(img, (k, 1))
    if rng.random() < strength:
        img = np.clip(img * 2.0 ** float(rng.uniform(-1.0, 0.6)), 0.0, 1.0) ** float(rng.uniform(0.75, 1.35))
    if rng.random() < strength:
        img = img * rng.uniform(0.85, 1.15, 3).astype(np.float32)[None, None, :]
    if rng.random() < strength:
        img = img + rng.normal(0.0, float(rng.uniform(1.0, 6.0)) / 255.0, img.shape).astype(np.float32)
    out = np.clip(img * 255.0 + 0.5, 0, 255).astype(np.uint8)
    if rng.random() < strength:
        ok, buf = cv2.imencode(".jpg", out[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, int(rng.integers(35, 91))])
        if ok:
            out = np.ascontiguousarray(cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1])
    return out
