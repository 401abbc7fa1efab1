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


# ------------------------------------------------------------------- generator v2: more families
# (new functions only: the v1 textures above draw exactly what they drew, so v1 scenes stay byte-identical)
def jitter(rng: np.random.Generator, tex: Texture, gain=(0.7, 1.25), tint: float = 0.08) -> Texture:
    """A texture's brightness scaled by a random gain and its channels tinted by up to ``tint`` each."""
    g = rng.uniform(*gain) * (1.0 + rng.uniform(-tint, tint, 3))
    return np.clip(tex.astype(np.float32) * g[None, None, :], 0, 255).astype(np.uint8)


def paint(rng: np.random.Generator, size: int = 256) -> Texture:
    """Painted wall: one flat colour with a faint mottle and, sometimes, roller streaks (most real walls)."""
    base = random_color(rng, sat=(0.0, 0.35), val=(0.45, 0.97))
    img = _shade(base, fbm(rng, size, base_cells=3, octaves=5), rng.uniform(0.03, 0.1))
    if rng.random() < 0.4:
        streak = fbm(rng, size, base_cells=2, octaves=2)[:, :1] * np.ones((1, size), np.float32)
        img *= (0.97 + 0.06 * streak)[..., None]
    return _to_uint8(img)


def concrete(rng: np.random.Generator, size: int = 512) -> Texture:
    """Bare concrete: grey mottle, dark pores and, sometimes, formwork joints."""
    base = random_color(rng, sat=(0.0, 0.08), val=(0.35, 0.75))
    img = _shade(base, 0.6 * fbm(rng, size, base_cells=4, octaves=6) + 0.4 * fbm(rng, size, 48, 2), 0.35)
    pores = fbm(rng, size, base_cells=96, octaves=1) > rng.uniform(0.9, 0.97)
    img[pores] *= 0.55
    if rng.random() < 0.5:
        p = size // int(rng.choice([2, 4]))
        img[::p, :] *= 0.7
        img[:, ::p] *= 0.75
    return _to_uint8(img)


def brick(rng: np.random.Generator, size: int = 512) -> Texture:
    """Brick courses in running bond: per-brick colour, mortar joints, surface noise."""
    base = random_color(rng, hue=(0.0, 0.08), sat=(0.3, 0.7), val=(0.3, 0.7))
    if rng.random() < 0.25:
        base = random_color(rng, sat=(0.0, 0.15), val=(0.6, 0.95))  # painted brick
    rows = int(rng.choice([8, 12, 16]))
    bh = size // rows
    bw = bh * 2
    img = np.zeros((size, size, 3), np.float32)
    noise = fbm(rng, size, base_cells=32, octaves=3)
    for r in range(rows):
        off = (bw // 2) * (r % 2)
        for x0 in range(-off, size, bw):
            img[r * bh : (r + 1) * bh, max(x0, 0) : x0 + bw] = base * rng.uniform(0.75, 1.2)
    img *= (0.8 + 0.4 * noise)[..., None]
    mortar = random_color(rng, sat=(0.0, 0.1), val=(0.55, 0.85))
    g = max(2, bh // 8)
    for r in range(rows):
        img[r * bh : r * bh + g] = mortar
        off = (bw // 2) * (r % 2)
        for x0 in range(-off, size, bw):
            if x0 >= 0:
                img[r * bh : (r + 1) * bh, x0 : x0 + g] = mortar
    return _to_uint8(img)


def marble(rng: np.random.Generator, size: int = 512) -> Texture:
    """Polished stone: a pale or dark base with a few thin, gently warped veins."""
    base = random_color(rng, sat=(0.0, 0.2), val=(0.2, 0.95))
    vein = base * rng.uniform(0.45, 0.75) if base.mean() > 0.5 else np.minimum(base * 1.8 + 0.15, 1.0)
    y, x = np.mgrid[0:size, 0:size].astype(np.float32)
    a = rng.uniform(0, np.pi)
    warp = fbm(rng, size, base_cells=3, octaves=5) * rng.uniform(1.5, 3.0)
    phase = (x * np.cos(a) + y * np.sin(a)) * 2 * np.pi / size * int(rng.integers(1, 3)) + warp
    v = np.exp(-(np.sin(phase) ** 2) / 0.015) * rng.uniform(0.4, 0.8)
    img = base[None, None] * (1 - v[..., None]) + vein[None, None] * v[..., None]
    img *= (0.93 + 0.14 * fbm(rng, size, base_cells=8, octaves=3))[..., None]
    return _to_uint8(img)


def photo_noise(rng: np.random.Generator, size: int = 512) -> Texture:
    """Photographic-looking surface (a scan's baked texture): a muted colour whose brightness wanders over
    several scales, with a slight drift of hue across the tile, fine grain and a few smudges."""
    base = random_color(rng, sat=(0.0, 0.25), val=(0.35, 0.9))
    lum = fbm(rng, size, base_cells=int(rng.choice([2, 4, 8])), octaves=7)
    chroma = [0.96 + 0.08 * fbm(rng, size, base_cells=2, octaves=3) for _ in range(3)]
    grain = fbm(rng, size, base_cells=128, octaves=2)
    img = np.stack([base[k] * chroma[k] for k in range(3)], -1)
    img *= (0.78 + 0.34 * lum + 0.08 * (grain - 0.5))[..., None]
    smudge = fbm(rng, size, base_cells=6, octaves=3) > 0.85
    img[smudge] *= rng.uniform(0.85, 0.95)
    return _to_uint8(img)


def parquet(rng: np.random.Generator, size: int = 512) -> Texture:
    """Parquet: small planks in a herringbone-like checker of alternating directions."""
    base = random_color(rng, hue=(0.04, 0.12), sat=(0.3, 0.7), val=(0.3, 0.85))
    n = int(rng.choice([4, 8]))
    cell = size // n
    img = np.zeros((size, size, 3), np.float32)
    y, x = np.mgrid[0:cell, 0:cell].astype(np.float32)
    for i in range(n):
        for j in range(n):
            grain = 0.5 + 0.5 * np.sin(((x if (i + j) % 2 else y) + rng.uniform(0, 9)) * rng.uniform(0.6, 1.4))
            tone = base * rng.uniform(0.8, 1.2)
            block = _shade(tone, grain, 0.25)
            k = max(2, cell // 4)
            if (i + j) % 2:
                block[::k] *= 0.6
            else:
                block[:, ::k] *= 0.6
            img[i * cell : (i + 1) * cell, j * cell : (j + 1) * cell] = block
    return _to_uint8(img)


def linoleum(rng: np.random.Generator, size: int = 256) -> Texture:
    """Vinyl or linoleum flooring: a flat colour with fine speckle."""
    base = random_color(rng, sat=(0.0, 0.5), val=(0.3, 0.9))
    img = _shade(base, fbm(rng, size, base_cells=64, octaves=2), rng.uniform(0.1, 0.3))
    return _to_uint8(img)


def window_view(rng: np.random.Generator, h: int = 192, w: int = 256) -> Texture:
    """The outside through a window: a bright sky gradient over blurred silhouettes of buildings or trees."""
    top, bottom = random_color(rng, hue=(0.5, 0.65), sat=(0.1, 0.6), val=(0.75, 1.0)), np.array([0.95, 0.95, 0.9])
    t = np.linspace(0, 1, h, dtype=np.float32)[:, None, None]
    img = (top * (1 - t) + bottom * t) * np.ones((h, w, 3), np.float32)
    horizon = int(h * rng.uniform(0.45, 0.8))
    x = 0
    while x < w:
        bw = int(rng.integers(w // 12, w // 3))
        bh = int(rng.integers(h // 10, horizon))
        col = random_color(rng, sat=(0.0, 0.5), val=(0.25, 0.7))
        if rng.random() < 0.5:  # a tree
            cv2.circle(img, (x + bw // 2, horizon - bh // 2), max(3, bw // 2), tuple(map(float, col)), -1)
        else:
            img[horizon - bh : h, x : x + bw] = col
        x += bw
    img = cv2.GaussianBlur(img, (0, 0), rng.uniform(1.0, 3.0))
    return _to_uint8(np.minimum(img * rng.uniform(1.0, 1.3), 1.0))


def door_panel(rng: np.random.Generator, h: int = 256, w: int = 128) -> Texture:
    """A door leaf: painted or wooden, with two or four recessed panels."""
    base = random_color(rng, sat=(0.0, 0.4), val=(0.3, 0.95))
    if rng.random() < 0.4:
        base = random_color(rng, hue=(0.05, 0.11), sat=(0.35, 0.7), val=(0.3, 0.7))
    img = _shade(base, fbm(rng, max(h, w), base_cells=4, octaves=4)[:h, :w], 0.1)
    panels = [(0.1, 0.08, 0.45, 0.92), (0.55, 0.08, 0.92, 0.92)] if rng.random() < 0.5 else [(0.1, 0.1, 0.9, 0.9)]
    for y0, x0, y1, x1 in panels:
        a, b = (int(y0 * h), int(x0 * w)), (int(y1 * h), int(x1 * w))
        img[a[0] : b[0], a[1] : b[1]] *= 0.88
        img[a[0] : a[0] + 2, a[1] : b[1]] *= 0.7
        img[a[0] : b[0], a[1] : a[1] + 2] *= 0.7
    return _to_uint8(img)


def whiteboard(rng: np.random.Generator, h: int = 128, w: int = 256) -> Texture:
    """A whiteboard with faint marker strokes."""
    img = np.full((h, w, 3), 0.93, np.float32)
    for _ in range(int(rng.integers(0, 9))):
        col = tuple(float(v) for v in random_color(rng, sat=(0.5, 1.0), val=(0.2, 0.7)))
        pts = rng.integers(0, [w, h], size=(int(rng.integers(2, 6)), 2)).astype(np.int32)
        cv2.polylines(img, [pts], False, col, 2, cv2.LINE_AA)
    return _to_uint8(img)
