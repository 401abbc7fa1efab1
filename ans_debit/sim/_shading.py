"""The renderer's shading as one compiled pass over the pixels (numba): the colours of
``Renderer._shade_numpy``, bit for bit (every operation in the same float32 order, no contraction into
fused multiply-adds: numba compiles without ``fastmath``). ``tests/test_render.py`` compares the two.

Per pixel: the texture coordinates interpolated from the hit triangle's corners, wrapped, the nearest texel
of its material in the atlas, the corner lighting of the side the camera sees interpolated likewise, times
the light's colour (and the mesh's corner colours, where it has them), clipped at 255 and truncated.
"""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True, nogil=True)
def shade(prim, bary, hit, side_tab, per_view, n_tab, uvt, mh, mw, mh1, mw1, mwi, moff, atlas, shade_tab, lcol, cc, has_cc, out):  # noqa: E501  # fmt: skip
    one = np.float32(1.0)
    top = np.float32(255.0)
    for i in range(prim.shape[0]):
        if not hit[i]:
            out[i, 0] = 0
            out[i, 1] = 0
            out[i, 2] = 0
            continue
        p = prim[i]
        a = bary[i, 0]
        b = bary[i, 1]
        u = uvt[0, p] + a * uvt[2, p] + b * uvt[4, p]
        v = uvt[1, p] + a * uvt[3, p] + b * uvt[5, p]
        u = u - np.float32(np.floor(u))
        v = v - np.float32(np.floor(v))
        fx = u * mw[p]
        if fx > mw1[p]:
            fx = mw1[p]
        fy = (one - v) * mh[p]
        if fy > mh1[p]:
            fy = mh1[p]
        texel = atlas[moff[p] + np.int64(fy) * mwi[p] + np.int64(fx)]
        sidx = p + np.int64(side_tab[(i // per_view) * n_tab + p]) * n_tab
        sh = shade_tab[0, sidx] + a * shade_tab[1, sidx] + b * shade_tab[2, sidx]
        w0 = (one - a) - b
        for c in range(3):
            sc = lcol[p, c] * sh
            if has_cc:
                sc = sc * ((cc[p, c] * w0 + cc[p, 3 + c] * a) + cc[p, 6 + c] * b)
            x = np.float32((texel >> (8 * c)) & 255) * sc
            if x > top:
                x = top
            out[i, c] = np.uint8(np.int64(x))
