"""Procedural textures for the embedded apartments (numpy + OpenCV, all randomness from a Generator).

Every texture is an ``(H, W, 3) uint8`` tile meant to be wrapped over ``tile_m`` metres of surface. Detail
is built on several scales at once (fractal noise from ~2 cm to ~1 m, plus structure: planks, grout,
weave, motifs, poster layouts), so a 16x16 image patch seen from 1 to 5 m away (0.3 to 1.4 m of surface)
holds something distinctive to match.
"""

from __future__ import annotations

import colorsys
import string

import cv2
import numpy as np

Texture = np.ndarray


def fbm(rng: np.random.Generator, size: int, base_cells: int = 4, octaves: int = 5, gain: float = 0.55) -> np.ndarray:
    """Tileable fractal value noise in [0, 1], ``(size, size) float32``: octaves of bicubic-upsampled random
    grids, wrapped so the tile repeats without a seam."""
    out = np.zeros((size, size), np.float32)
    amp, total = 1.0, 0.0
    cells = base_cells
    for _ in range(octaves):
        cells = min(cells, size)
        grid = rng.random((cells, cells)).astype(np.float32)
        pad = np.pad(grid, 2, mode="wrap")
        scale = size / cells
        up = cv2.resize(
            pad, (int(round(pad.shape[1] * scale)), int(round(pad.shape[0] * scale))), interpolation=cv2.INTER_CUBIC
        )
        o = int(round(2 * scale))
        out += amp * up[o : o + size, o : o + size]
        total += amp
        amp *= gain
        cells *= 2
    out /= total
    lo, hi = np.percentile(out, [1, 99])
    return np.clip((out - lo) / max(hi - lo, 1e-6), 0.0, 1.0)


def random_color(rng: np.random.Generator, hue=None, sat=(0.2, 0.7), val=(0.4, 0.9)) -> np.ndarray:
    """An RGB colour in [0, 1] from HSV ranges (hue a float or a (lo, hi) range, both in [0, 1])."""
    if hue is None:
        h = rng.random()
    elif isinstance(hue, tuple):
        h = rng.uniform(*hue) % 1.0
    else:
        h = float(hue)
    return np.array(colorsys.hsv_to_rgb(h, rng.uniform(*sat), rng.uniform(*val)), np.float32)


def _to_uint8(img: np.ndarray) -> Texture:
    return np.clip(img * 255.0 + 0.5, 0, 255).astype(np.uint8)


def _shade(base: np.ndarray, field: np.ndarray, contrast: float) -> np.ndarray:
    """base colour modulated by a [0, 1] field: base * (1 - contrast/2 + contrast * field)."""
    return base[None, None, :] * (1.0 - contrast / 2 + contrast * field[..., None])


def wood(rng: np.random.Generator, size: int = 512, planks: int = 6) -> Texture:
    """Wooden planks: warped grain along X, per-plank tone and length offsets, dark seams."""
    base = random_color(rng, hue=(0.05, 0.11), sat=(0.35, 0.7), val=(0.35, 0.8))
    y, x = np.mgrid[0:size, 0:size].astype(np.float32)
    warp = fbm(rng, size, base_cells=3, octaves=3) * 12.0
    grain = 0.5 + 0.5 * np.sin((y + warp * 3.0) * (2 * np.pi * rng.uniform(10, 22) / size) * 2.0)
    fine = fbm(rng, size, base_cells=32, octaves=3)
    field = 0.55 * grain + 0.45 * fine
    img = _shade(base, field, 0.5)
    plank_h = size // planks
    for p in range(planks):
        y0, y1 = p * plank_h, (p + 1) * plank_h if p < planks - 1 else size
        img[y0:y1] *= rng.uniform(0.78, 1.18)
        img[y0 : y0 + 2] *= 0.45
        for cut in rng.uniform(0, size, size=rng.integers(1, 3)):
            c = int(cut)
            img[y0:y1, max(c - 1, 0) : c + 1] *= 0.5
    return _to_uint8(img)


def tiles(rng: np.random.Generator, size: int = 512, n: int | None = None) -> Texture:
    """Square tiles with grout lines, per-tile colour jitter, optional two-colour checker and speckle."""
    n = n or int(rng.choice([4, 6, 8, 10]))
    a = random_color(rng, sat=(0.0, 0.35), val=(0.55, 0.95))
    b = random_color(rng, sat=(0.1, 0.6), val=(0.3, 0.85)) if rng.random() < 0.5 else a
    speck = fbm(rng, size, base_cells=64, octaves=2)
    t = size // n
    idx = np.minimum(np.arange(size) // t, n - 1)
    ii, jj = np.meshgrid(idx, idx, indexing="ij")
    jitter = rng.uniform(0.85, 1.12, (n, n))[ii, jj][..., None]
    img = np.where(((ii + jj) % 2 == 0)[..., None], a, b) * jitter
    img *= (0.85 + 0.3 * speck)[..., None]
    grout = random_color(rng, sat=(0.0, 0.1), val=(0.25, 0.6))
    g = max(2, t // 24)
    for k in range(n):
        img[k * t : k * t + g, :] = grout
        img[:, k * t : k * t + g] = grout
    return _to_uint8(img)


def carpet(rng: np.random.Generator, size: int = 512) -> Texture:
    """Carpet: fine fibre noise over a large mottled pattern, sometimes with a woven border motif."""
    base = random_color(rng, sat=(0.2, 0.7), val=(0.3, 0.8))
    alt = random_color(rng, sat=(0.2, 0.7), val=(0.3, 0.8))
    blobs = fbm(rng, size, base_cells=3, octaves=4)
    fibre = fbm(rng, size, base_cells=128, octaves=2)
    img = base[None, None] * (1 - blobs[..., None]) + alt[None, None] * blobs[..., None]
    img *= (0.75 + 0.5 * fibre)[..., None]
    if rng.random() < 0.5:
        period = int(rng.choice([32, 64]))
        y, x = np.mgrid[0:size, 0:size]
        motif = ((x // period + y // period) % 2 == 0) & (
            ((x % period) - period / 2) ** 2 + ((y % period) - period / 2) ** 2 < (period / 3) ** 2
        )
        img[motif] *= 0.7
    return _to_uint8(img)


def wallpaper(rng: np.random.Generator, size: int = 512) -> Texture:
    """Painted plaster or wallpaper: mottled base plus one of stripes, dots, diamonds or stencilled motifs,
    with low-frequency stains so that no two metres of wall look the same."""
    base = random_color(rng, sat=(0.05, 0.45), val=(0.6, 0.95))
    ink = base * rng.uniform(0.55, 0.85) if rng.random() < 0.6 else random_color(rng, sat=(0.2, 0.6), val=(0.3, 0.8))
    mottle = fbm(rng, size, base_cells=4, octaves=6)
    img = _shade(base, mottle, 0.22)
    y, x = np.mgrid[0:size, 0:size].astype(np.float32)
    kind = rng.integers(0, 5)
    period = float(rng.choice([16, 24, 32, 48, 64]))
    if kind == 0:  # stripes
        mask = (x % period) < period * rng.uniform(0.2, 0.5)
    elif kind == 1:  # dots
        r = period * rng.uniform(0.12, 0.3)
        mask = ((x % period) - period / 2) ** 2 + ((y % period) - period / 2) ** 2 < r * r
    elif kind == 2:  # diamonds
        mask = (np.abs((x % period) - period / 2) + np.abs((y % period) - period / 2)) < period * 0.3
    elif kind == 3:  # stencilled random glyph motifs
        mask = np.zeros((size, size), bool)
        cell = int(period)
        canvas = np.zeros((size, size), np.uint8)
        for cy in range(0, size, cell):
            for cx in range(0, size, cell):
                ch = rng.choice(list("XO+*#%&@"))
                cv2.putText(
                    canvas,
                    ch,
                    (cx + cell // 5, cy + 4 * cell // 5),
                    cv2.FONT_HERSHEY_SIMPLEX,
                    cell / 32.0,
                    255,
                    max(1, cell // 16),
                    cv2.LINE_AA,
                )
        mask = canvas > 127
    else:  # plain plaster: only the mottle plus cracks/stains
        mask = fbm(rng, size, base_cells=16, octaves=3) > 0.8
    img[mask] = img[mask] * 0.35 + ink * 0.65
    stains = fbm(rng, size, base_cells=2, octaves=3)
    img *= (0.85 + 0.25 * stains)[..., None]
    return _to_uint8(img)


def plaster(rng: np.random.Generator, size: int = 256) -> Texture:
    """Ceiling plaster: near-white with soft mottling and faint trowel marks."""
    base = random_color(rng, sat=(0.0, 0.08), val=(0.85, 0.97))
    img = _shade(base, fbm(rng, size, base_cells=4, octaves=6), 0.18)
    marks = fbm(rng, size, base_cells=24, octaves=2) > 0.85
    img[marks] *= 0.93
    return _to_uint8(img)


def fabric(rng: np.random.Generator, size: int = 256) -> Texture:
    """Woven fabric: a cross-hatched weave with colour noise, sometimes plaid bands."""
    base = random_color(rng, sat=(0.3, 0.8), val=(0.25, 0.8))
    y, x = np.mgrid[0:size, 0:size].astype(np.float32)
    weave = 0.5 + 0.25 * np.sin(x * 2 * np.pi / 4) + 0.25 * np.sin(y * 2 * np.pi / 4)
    noise = fbm(rng, size, base_cells=8, octaves=4)
    img = _shade(base, 0.4 * weave + 0.6 * noise, 0.45)
    if rng.random() < 0.5:
        band = random_color(rng, sat=(0.3, 0.8), val=(0.3, 0.9))
        p = int(rng.choice([32, 64]))
        m = ((x % p) < p / 4) | ((y % p) < p / 4)
        img[m] = img[m] * 0.5 + band * 0.5
    return _to_uint8(img)


def solid(rng: np.random.Generator, size: int = 128, color=None, noise: float = 0.15) -> Texture:
    """A near-uniform material (metal, plastic, painted wood) with a little noise."""
    c = random_color(rng) if color is None else np.asarray(color, np.float32)
    return _to_uint8(_shade(c, fbm(rng, size, base_cells=8, octaves=3), noise))


def leaves(rng: np.random.Generator, size: int = 256) -> Texture:
    """Foliage: many overlapping leaf ellipses in shades of green."""
    img = np.zeros((size, size, 3), np.float32)
    img[:] = random_color(rng, hue=(0.25, 0.38), sat=(0.5, 0.9), val=(0.1, 0.3))
    for _ in range(int(size * size / 180)):
        c = tuple(float(v) for v in random_color(rng, hue=(0.22, 0.40), sat=(0.4, 0.9), val=(0.25, 0.75)))
        cx, cy = (int(v) for v in rng.integers(0, size, 2))
        ax = (int(rng.integers(4, 14)), int(rng.integers(2, 6)))
        cv2.ellipse(img, (cx, cy), ax, float(rng.uniform(0, 180)), 0, 360, c, -1, cv2.LINE_AA)
    return _to_uint8(img)


def poster(rng: np.random.Generator, h: int = 192, w: int = 256) -> Texture:
    """A picture with structured random content: gradient background, shapes, lines, a title in letters."""
    c0, c1 = random_color(rng, val=(0.3, 1.0)), random_color(rng, val=(0.2, 1.0))
    t = np.linspace(0, 1, h, dtype=np.float32)[:, None, None]
    img = (c0 * (1 - t) + c1 * t) * np.ones((h, w, 3), np.float32)
    for _ in range(int(rng.integers(4, 12))):
        col = tuple(float(v) for v in random_color(rng, sat=(0.4, 1.0), val=(0.2, 1.0)))
        kind = rng.integers(0, 4)
        p = (int(rng.integers(0, w)), int(rng.integers(0, h)))
        if kind == 0:
            cv2.circle(img, p, int(rng.integers(8, h // 3)), col, -1 if rng.random() < 0.7 else 3, cv2.LINE_AA)
        elif kind == 1:
            q = (int(rng.integers(0, w)), int(rng.integers(0, h)))
            cv2.rectangle(img, p, q, col, -1 if rng.random() < 0.7 else 3)
        elif kind == 2:
            q = (int(rng.integers(0, w)), int(rng.integers(0, h)))
            cv2.line(img, p, q, col, int(rng.integers(2, 8)), cv2.LINE_AA)
        else:
            pts = rng.integers(0, [w, h], size=(3, 2)).astype(np.int32)
            cv2.fillPoly(img, [pts], col, cv2.LINE_AA)
    frame = max(3, w // 40)
    img[:frame], img[-frame:], img[:, :frame], img[:, -frame:] = 0.1, 0.1, 0.1, 0.1
    out = _to_uint8(img)
    word = "".join(rng.choice(list(string.ascii_uppercase), size=int(rng.integers(3, 8))))
    ink = tuple(int(v) for v in (random_color(rng, val=(0.0, 1.0)) * 255))
    cv2.putText(out, word, (int(w * 0.08), int(h * 0.85)), cv2.FONT_HERSHEY_DUPLEX, w / 260.0, ink, 2, cv2.LINE_AA)
    return out


def books(rng: np.random.Generator, size: int = 256) -> Texture:
    """Rows of book spines of varied widths and colours, with title bands."""
    img = np.zeros((size, size, 3), np.float32)
    rows = 4
    rh = size // rows
    for r in range(rows):
        x = 0
        while x < size:
            bw = int(rng.integers(6, 20))
            c = random_color(rng, sat=(0.3, 0.9), val=(0.2, 0.85))
            top = r * rh + int(rng.integers(0, rh // 4))
            img[top : (r + 1) * rh, x : x + bw] = c
            band = top + int(rng.integers(4, max(5, rh // 2)))
            img[band : band + 3, x : x + bw] = c * 0.4 + 0.5
            x += bw + 1
        img[(r + 1) * rh - 3 : (r + 1) * rh] = 0.25
    return _to_uint8(img)
