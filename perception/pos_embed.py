"""Position embeddings: CroCo's two kinds, with the details that decide parity with its checkpoints.

2-D sin-cos (``cosine``). A fixed table (rows x cols, D) added to the tokens (row-major token order). The
first D/2 channels encode the token's *column* index and the last D/2 its *row* index (CroCo builds the
grid with the width first); each half is MAE's 1-D table: D/4 sines then D/4 cosines of ``pos * w_i`` with
``w_i = 1 / 10000^(i / (D/4))``, i = 0 .. D/4 - 1.

2-D RoPE (``RoPE<f>``, CroCo v2: f = 100). Applied to queries and keys in every attention (self and
cross, each side with its own positions), nothing added to the tokens. Each head's channels (size d) are
split into two halves of size d/2: the first is rotated by the token's row, the second by its column. A
half of size h is rotated "rotate-half" style: channel j is paired with j + h/2, both turned by
``pos * f^(-2k/h)`` with k = j mod h/2. Positions are integer patch coordinates.
"""

from __future__ import annotations

import numpy as np
import torch


def sincos_1d(dim: int, pos: np.ndarray) -> np.ndarray:
    """(M, dim) table: dim/2 sines then dim/2 cosines of pos * 1/10000^(i/(dim/2))."""
    assert dim % 2 == 0
    omega = 1.0 / 10000 ** (np.arange(dim // 2, dtype=np.float64) / (dim / 2.0))
    out = np.asarray(pos, np.float64).reshape(-1)[:, None] * omega[None]
    return np.concatenate([np.sin(out), np.cos(out)], axis=1)


def sincos_2d(dim: int, rows: int, cols: int) -> np.ndarray:
    """(rows * cols, dim) float32, row-major tokens: columns in the first half of the channels, rows in the
    second."""
    assert dim % 4 == 0, "2-D sin-cos embeddings need a dimension divisible by 4"
    r, c = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    return np.concatenate([sincos_1d(dim // 2, c), sincos_1d(dim // 2, r)], axis=1).astype(np.float32)


def patch_positions(batch: int, rows: int, cols: int, device=None) -> torch.Tensor:
    """(B, rows * cols, 2) long: (row, col) of each token in row-major order."""
    r, c = torch.meshgrid(torch.arange(rows, device=device), torch.arange(cols, device=device), indexing="ij")
    pos = torch.stack([r.reshape(-1), c.reshape(-1)], -1)
    return pos[None].expand(batch, -1, -1)


class RoPE2D(torch.nn.Module):
    """2-D rotary embedding (module docstring). ``forward(x (B, H, N, d), pos (B, N, 2)) -> (B, H, N, d)``."""

    def __init__(self, freq: float = 100.0):
        super().__init__()
        self.freq = float(freq)
        self._cache: dict = {}

    def _cos_sin(self, half: int, n_pos: int, device, dtype):
        key = (half, n_pos, device, dtype)
        if key not in self._cache:
            inv = 1.0 / self.freq ** (torch.arange(0, half, 2, dtype=torch.float64) / half)
            ang = torch.arange(n_pos, dtype=torch.float64)[:, None] * inv[None]
            ang = torch.cat([ang, ang], -1)
            self._cache[key] = (ang.cos().to(device, dtype), ang.sin().to(device, dtype))
        return self._cache[key]

    @staticmethod
    def _rotate_half(x: torch.Tensor) -> torch.Tensor:
        a, b = x.chunk(2, dim=-1)
        return torch.cat([-b, a], dim=-1)

    def _rope_1d(self, x: torch.Tensor, pos: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor) -> torch.Tensor:
        c, s = cos[pos][:, None], sin[pos][:, None]  # (B, 1, N, h)
        return x * c + self._rotate_half(x) * s

    def forward(self, x: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
        d = x.shape[-1]
        assert d % 4 == 0, "2-D RoPE needs a head dimension divisible by 4"
        cos, sin = self._cos_sin(d // 2, int(pos.max()) + 1, x.device, x.dtype)
        y, xx = x.chunk(2, dim=-1)
        return torch.cat([self._rope_1d(y, pos[..., 0], cos, sin), self._rope_1d(xx, pos[..., 1], cos, sin)], -1)
