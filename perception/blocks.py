"""Transformer blocks with CroCo's parameter names (so its checkpoints load key for key).

Shapes: B batch, N tokens, C channels, H heads, d = C / H.

- ``PatchEmbed``: ``proj`` a 16 x 16 stride-16 convolution; (B, 3, S, S) -> tokens (B, N, C) and their
  (row, col) positions (B, N, 2).
- ``Attention`` (``qkv``, ``proj``) and ``CrossAttention`` (``projq``, ``projk``, ``projv``, ``proj``):
  scaled dot product with scale 1/sqrt(d), biases on every projection, optional RoPE on q and k.
- ``Block`` (encoder, pre-norm): x += SA(norm1 x); x += MLP(norm2 x).
- ``DecoderBlock``: x += SA(norm1 x); x += CA(norm2 x, norm_y y); x += MLP(norm3 x). The goal tokens y
  are the same in every block, so their keys and values (``memory``) can be computed once per goal.
- ``Adapter`` (AdaptFormer, Chen et al. 2022): a bottleneck MLP in parallel with a block's MLP, scaled;
  its up-projection starts at zero so a model with fresh adapters computes what it computed without.
  Blocks without adapters hold ``nn.Identity``-like no-ops, so ``forward`` has no branches on the config.
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from .pos_embed import patch_positions


def layer_norm(dim: int) -> nn.LayerNorm:
    return nn.LayerNorm(dim, eps=1e-6)


class PointwiseConv2d(nn.Conv2d):
    """A 1 x 1 convolution (no padding) whose stride is taken by subsampling its input first: the same output
    and the same parameters as ``nn.Conv2d(cin, cout, 1, stride)``, so checkpoints load unchanged.

    Why: oneDNN 3.x's AVX2 1 x 1 backward-weights kernel (the path of every x86 CPU without AVX-512: AMD
    desktops and servers, older Intel) computes wrong weight gradients, or writes past its workspace and
    aborts the process, for a strided 1 x 1 convolution of a channels-last input with fewer input channels
    than its 8-channel block. Channels-last inputs are what a permuted (B, H, W, 3) frame gives, and they are
    a third faster to train on here, so the layout stays; the stride-1 kernel is right at every channel
    count. ``ans-debit check gradients`` and the test suite's convolution audit (``ans_debit.training.gradcheck``) flag
    a plain strided 1 x 1 convolution of such an input."""

    def __init__(self, cin: int, cout: int, stride: int = 1, bias: bool = True):
        super().__init__(cin, cout, 1, stride, 0, bias=bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, cin, H, W) -> (B, cout, ceil(H / stride), ceil(W / stride))."""
        sh, sw = self.stride
        if sh > 1 or sw > 1:
            x = x[:, :, ::sh, ::sw]
        return F.conv2d(x, self.weight, self.bias)


class PatchEmbed(nn.Module):
    def __init__(self, img_size: int, patch_size: int, dim: int):
        super().__init__()
        self.img_size, self.patch_size = img_size, patch_size
        self.grid = (img_size // patch_size, img_size // patch_size)
        self.proj = nn.Conv2d(3, dim, kernel_size=patch_size, stride=patch_size)

    def forward(self, img: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, 3, S, S) -> tokens (B, N, C), positions (B, N, 2)."""
        B, _, H, W = img.shape
        if (H, W) != (self.img_size, self.img_size):
            raise ValueError(f"images must be {self.img_size} x {self.img_size}, not {H} x {W}")
        x = self.proj(img)
        return x.flatten(2).transpose(1, 2), patch_positions(B, x.shape[2], x.shape[3], img.device)


class ConvPatchEmbed(PatchEmbed):
    """``PatchEmbed``'s interface, with a convolutional stem in place of the single patch convolution:
    log2(patch_size) 3 x 3 stride-2 convolutions (padding 1, GELU after each; channels doubling up to
    ``dim``), then ``proj``, a 1 x 1 convolution (stride 1) to ``dim``."""

    def __init__(self, img_size: int, patch_size: int, dim: int):
        super().__init__(img_size, patch_size, dim)
        n = patch_size.bit_length() - 1
        widths = [3] + [max(dim >> (n - 1 - k), 8) for k in range(n)]
        layers: list[nn.Module] = []
        for cin, cout in zip(widths[:-1], widths[1:]):
            layers += [nn.Conv2d(cin, cout, 3, 2, 1), nn.GELU()]
        self.stem = nn.Sequential(*layers)
        self.proj = nn.Conv2d(widths[-1], dim, 1)

    def forward(self, img: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        B, _, H, W = img.shape
        if (H, W) != (self.img_size, self.img_size):
            raise ValueError(f"images must be {self.img_size} x {self.img_size}, not {H} x {W}")
        x = self.proj(self.stem(img))
        return x.flatten(2).transpose(1, 2), patch_positions(B, x.shape[2], x.shape[3], img.device)


class Mlp(nn.Module):
    def __init__(self, dim: int, hidden: int):
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(self.act(self.fc1(x)))


class Adapter(nn.Module):
    """AdaptFormer's parallel bottleneck: scale * up(relu(down(x)))."""

    def __init__(self, dim: int, bottleneck: int, scale: float):
        super().__init__()
        self.down = nn.Linear(dim, bottleneck)
        self.up = nn.Linear(bottleneck, dim)
        self.scale = scale
        self.reset_parameters()

    def reset_parameters(self) -> None:
        nn.init.xavier_uniform_(self.down.weight)
        nn.init.zeros_(self.down.bias)
        nn.init.zeros_(self.up.weight)
        nn.init.zeros_(self.up.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.scale * self.up(F.relu(self.down(x)))


class NoAdapter(nn.Module):
    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.zeros((), dtype=x.dtype, device=x.device)


def _heads(x: torch.Tensor, h: int) -> torch.Tensor:
    B, N, C = x.shape
    return x.reshape(B, N, h, C // h).transpose(1, 2)  # (B, H, N, d)


def _attend(q, k, v, keep: bool):
    """Softmax attention (B, H, Nq, d) x (B, H, Nk, d); the weights (B, H, Nq, Nk) when ``keep``."""
    if not keep:
        return F.scaled_dot_product_attention(q, k, v), None
    w = (q @ k.transpose(-2, -1)) * q.shape[-1] ** -0.5
    w = w.softmax(-1)
    return w @ v, w


class Attention(nn.Module):
    def __init__(self, dim: int, heads: int, rope=None):
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)
        self.rope = rope

    def forward(self, x: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
        B, N, C = x.shape
        qkv = self.qkv(x).reshape(B, N, 3, self.heads, C // self.heads).permute(2, 0, 3, 1, 4)
        q, k, v = qkv[0], qkv[1], qkv[2]
        if self.rope is not None:
            q, k = self.rope(q, pos), self.rope(k, pos)
        out, _ = _attend(q, k, v, False)
        return self.proj(out.transpose(1, 2).reshape(B, N, C))


class CrossAttention(nn.Module):
    def __init__(self, dim: int, heads: int, rope=None):
        super().__init__()
        self.heads = heads
        self.projq = nn.Linear(dim, dim)
        self.projk = nn.Linear(dim, dim)
        self.projv = nn.Linear(dim, dim)
        self.proj = nn.Linear(dim, dim)
        self.rope = rope
        self.keep_attention = False
        self.attention: torch.Tensor | None = None
        """(B, H, Nq, Nk) weights of the last call when ``keep_attention`` is set."""

    def memory(self, y: torch.Tensor, ypos: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Keys and values (B, H, Nk, d) of the attended tokens ``y``, rotated where RoPE is on: what the
        goal contributes, computed once per goal image."""
        k, v = _heads(self.projk(y), self.heads), _heads(self.projv(y), self.heads)
        if self.rope is not None:
            k = self.rope(k, ypos)
        return k, v

    def forward(
        self,
        x: torch.Tensor,
        y: torch.Tensor | None,
        xpos: torch.Tensor,
        ypos: torch.Tensor | None,
        kv: tuple[torch.Tensor, torch.Tensor] | None = None,
    ) -> torch.Tensor:
        """Queries from ``x`` attend to ``y`` (or to its precomputed ``kv = memory(y, ypos)``)."""
        B, N, C = x.shape
        k, v = self.memory(y, ypos) if kv is None else kv
        q = _heads(self.projq(x), self.heads)
        if self.rope is not None:
            q = self.rope(q, xpos)
        if k.shape[0] != B:  # one goal for a batch of observations
            k, v = k.expand(B, -1, -1, -1), v.expand(B, -1, -1, -1)
        out, w = _attend(q, k, v, self.keep_attention)
        self.attention = w
        return self.proj(out.transpose(1, 2).reshape(B, N, C))


class Block(nn.Module):
    """Encoder block (pre-norm)."""

    def __init__(
        self, dim: int, heads: int, mlp_ratio: float, rope=None, adapter_dim: int = 0, adapter_scale: float = 0.1
    ):
        super().__init__()
        self.norm1 = layer_norm(dim)
        self.attn = Attention(dim, heads, rope)
        self.norm2 = layer_norm(dim)
        self.mlp = Mlp(dim, int(dim * mlp_ratio))
        self.adapter = Adapter(dim, adapter_dim, adapter_scale) if adapter_dim else NoAdapter()

    def forward(self, x: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
        x = x + self.attn(self.norm1(x), pos)
        h = self.norm2(x)
        return x + self.mlp(h) + self.adapter(h)


class DecoderBlock(nn.Module):
    """Decoder block: self-attention on x, cross-attention from x to y, MLP (all pre-norm)."""

    def __init__(
        self,
        dim: int,
        heads: int,
        mlp_ratio: float,
        rope=None,
        norm_mem: bool = True,
        adapter_dim: int = 0,
        adapter_scale: float = 0.1,
    ):
        super().__init__()
        self.norm1 = layer_norm(dim)
        self.attn = Attention(dim, heads, rope)
        self.cross_attn = CrossAttention(dim, heads, rope)
        self.norm2 = layer_norm(dim)
        self.norm3 = layer_norm(dim)
        self.mlp = Mlp(dim, int(dim * mlp_ratio))
        self.norm_y = layer_norm(dim) if norm_mem else nn.Identity()
        self.adapter = Adapter(dim, adapter_dim, adapter_scale) if adapter_dim else NoAdapter()

    def memory(self, y: torch.Tensor, ypos: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The cross-attention's keys and values of the goal tokens ``y`` (they do not change in the
        decoder, so a goal's are computed once)."""
        return self.cross_attn.memory(self.norm_y(y), ypos)

    def forward(
        self,
        x: torch.Tensor,
        y: torch.Tensor | None,
        xpos: torch.Tensor,
        ypos: torch.Tensor | None,
        kv: tuple[torch.Tensor, torch.Tensor] | None = None,
    ) -> torch.Tensor:
        x = x + self.attn(self.norm1(x), xpos)
        if kv is None:
            kv = self.memory(y, ypos)
        x = x + self.cross_attn(self.norm2(x), None, xpos, None, kv)
        h = self.norm3(x)
        return x + self.mlp(h) + self.adapter(h)
