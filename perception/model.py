"""The DEBiT binocular model, laid out as CroCo's so that CroCo and DEBiT checkpoints load key for key.

    b(x_obs, x_goal) = g(D(E(x_obs), E(x_goal)))

- E (``patch_embed``, ``enc_blocks``, ``enc_norm``): a ViT applied to each image with the same weights;
  (B, 3, S, S) -> tokens (B, N, C_enc), N = (S / 16)^2 = 49 at 112 px.
- D (``decoder_embed``, ``dec_blocks``, ``dec_norm``): both token sets go through ``decoder_embed``
  (C_enc -> C_dec); each block lets the observation tokens attend to themselves, then to the goal tokens
  (cross-attention, queries from the observation), then an MLP. Out: (B, N, C_dec).
- g (``head.proj``, DEBiT's LinearHead): C_dec -> 64 per patch, flattened to (B, N * 64) = (B, 3136).
- The RPEV head (``rpev_head``): LayerNorm, ReLU, Linear(N * 64 -> 1024), then three linear outputs: t
  (3), R (9 values projected to SO(3) by roma's special Procrustes), v (1, no activation). The LayerNorm
  is ours (released DEBiT files have no RPEV head): without it, training drove every one of the 3,136
  projected features negative within 1,400 steps (lr 3e-4, debit-n), the ReLU passed nothing, and t, R
  and v became constants (the L1 medians), with CroCo initialisation or without.
- The pooled RPEV head (``rpev_head = "pooled"``, ours too): the per-patch features (N, 64) through one
  LayerNorm and Linear(64 -> W) + GELU shared by every patch, mean- and max-pooled over the patches
  (2W), Linear(2W -> hidden) + GELU, then the same three outputs, and a co-visibility logit per
  observation patch (Linear(W -> 1)): is this patch of the observation seen in the goal image. The flat
  head's 3,136 x hidden input layer, updated by Adam (every weight moves by about lr a step), moved every
  prediction at once: v of all pairs jumped by ~0.3 from one step to the next at lr 1e-4; the shared
  layer has 64 x W weights. The co-visibility logits give the decoder a dense target (49 labels a pair
  instead of one).
- CroCo's pre-training parts (``croco_head``): ``mask_token`` (1, 1, C_dec) stands in for the masked
  patches of the first image in the decoder; ``prediction_head`` C_dec -> 16 * 16 * 3 pixels per patch.

Position embeddings (``pos_embed``): cosine tables ``enc_pos_embed`` / ``dec_pos_embed`` are buffers
rebuilt for the configured grid (never read from a checkpoint); RoPE has no buffers.

Images enter as uint8 RGB (B, S, S, 3) or float (B, 3, S, S) in [0, 1]; ``preprocess`` normalises with the
ImageNet mean and standard deviation, as CroCo and DEBiT do.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from .blocks import Adapter, Block, ConvPatchEmbed, DecoderBlock, PatchEmbed, layer_norm
from .config import DebitConfig, rope_frequency
from .pos_embed import RoPE2D, patch_positions, sincos_2d

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


class Tokens(NamedTuple):
    """Encoded image: ``x`` (B, N, C_enc) after ``enc_norm``, ``pos`` (B, N, 2) (row, col)."""

    x: torch.Tensor
    pos: torch.Tensor


class GoalMemory(NamedTuple):
    """What a goal image contributes to every step, computed once (``Binocular.goal_memory``): its
    ``tokens`` and, per decoder block, the cross-attention's keys and values ``kv`` (B, H, N, d) of them
    (after ``decoder_embed``, the position embedding and ``norm_y``)."""

    tokens: Tokens
    kv: tuple


def stack_memories(memories: list[GoalMemory]) -> GoalMemory:
    """Goal memories of one image each -> one of B images, in order (for ``Binocular.rpev_rows``)."""
    tokens = Tokens(torch.cat([m.tokens.x for m in memories]), torch.cat([m.tokens.pos for m in memories]))
    kv = tuple(
        (torch.cat([m.kv[b][0] for m in memories]), torch.cat([m.kv[b][1] for m in memories]))
        for b in range(len(memories[0].kv))
    )
    return GoalMemory(tokens, kv)


class RPEVOut(NamedTuple):
    """Batched RPEV prediction: ``t`` (B, 3) metres in the observation camera (x right, y down, z forward),
    ``R`` (B, 3, 3) in SO(3) (goal camera to observation camera), ``v`` (B,) visibility, ``R_raw`` (B, 3, 3)
    before the projection (for the rotation regulariser)."""

    t: torch.Tensor
    R: torch.Tensor
    v: torch.Tensor
    R_raw: torch.Tensor
    covis: torch.Tensor | None = None
    """(B, N) logits, the pooled head only: is each observation patch seen in the goal image."""


class LinearHead(nn.Module):
    """g: per-patch Linear(C_dec -> proj_dim), flattened: (B, N, C_dec) -> (B, N * proj_dim)."""

    def __init__(self, dec_dim: int, proj_dim: int):
        super().__init__()
        self.proj = nn.Linear(dec_dim, proj_dim)

    def forward(self, dec: torch.Tensor) -> torch.Tensor:
        return self.proj(dec).flatten(1)


class _Outputs(nn.Module):
    """What both RPEV heads share: the three linear outputs ``t``, ``rot``, ``vis`` on a hidden vector, their
    initialisation (Xavier weights, zero biases, the rotation output near the identity) and the projection
    of R on SO(3)."""

    def _outputs(self, hidden: int) -> None:
        self.t = nn.Linear(hidden, 3)
        self.rot = nn.Linear(hidden, 9)
        self.vis = nn.Linear(hidden, 1)

    def _reset(self, *linears: nn.Linear) -> None:
        self.norm.reset_parameters()
        for lin in (*linears, self.t, self.rot, self.vis):
            nn.init.xavier_uniform_(lin.weight)
            nn.init.zeros_(lin.bias)
        with torch.no_grad():
            self.rot.weight.mul_(0.01)
            self.rot.bias.copy_(torch.eye(3).reshape(-1))

    def _predict(self, h: torch.Tensor, covis: torch.Tensor | None = None) -> RPEVOut:
        R_raw = self.rot(h).reshape(-1, 3, 3)
        return RPEVOut(self.t(h), special_procrustes(R_raw), self.vis(h).squeeze(-1), R_raw, covis)


def special_procrustes(M: torch.Tensor) -> torch.Tensor:
    """The rotation nearest (Frobenius) to each 3 x 3 matrix of ``M`` (B, 3, 3): roma's differentiable one
    where gradients flow, and without them an SVD in float64 (U diag(1, 1, det(U V^T)) V^T), the same
    rotation at a twentieth of the cost of one navigator step's encoder call."""
    if torch.is_grad_enabled() and M.requires_grad:
        import roma

        return roma.special_procrustes(M)
    a = M.detach().to("cpu", torch.float64).numpy()
    U, _, Vt = np.linalg.svd(a)
    flip = np.ones(a.shape[:-1])
    flip[..., 2] = np.sign(np.linalg.det(U @ Vt))
    return torch.from_numpy((U * flip[..., None, :]) @ Vt).to(M.device, M.dtype)


class RPEVHead(_Outputs):
    """(B, N * proj_dim) -> t, R, v (module docstring)."""

    def __init__(self, in_dim: int, hidden: int):
        super().__init__()
        self.norm = layer_norm(in_dim)
        self.fc = nn.Linear(in_dim, hidden)
        self._outputs(hidden)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """Xavier weights, zero biases, a unit LayerNorm; the rotation output starts near the identity."""
        self._reset(self.fc)

    def forward(self, rep: torch.Tensor) -> RPEVOut:
        return self._predict(self.fc(torch.relu(self.norm(rep))))


class PooledRPEVHead(_Outputs):
    """(B, N * proj_dim) -> t, R, v and per-patch co-visibility logits (module docstring)."""

    def __init__(self, num_patches: int, proj_dim: int, hidden: int, width: int = 128):
        super().__init__()
        self.num_patches, self.proj_dim = num_patches, proj_dim
        self.norm = layer_norm(proj_dim)
        self.patch = nn.Linear(proj_dim, width)
        self.covis = nn.Linear(width, 1)
        self.fc = nn.Linear(2 * width, hidden)
        self._outputs(hidden)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        self._reset(self.patch, self.covis, self.fc)

    def forward(self, rep: torch.Tensor) -> RPEVOut:
        p = F.gelu(self.patch(self.norm(rep.reshape(rep.shape[0], self.num_patches, self.proj_dim))))
        h = F.gelu(self.fc(torch.cat([p.mean(1), p.amax(1)], -1)))
        return self._predict(h, self.covis(p).squeeze(-1))


class Binocular(nn.Module):
    def __init__(self, config: DebitConfig):
        super().__init__()
        cfg = self.config = config.check()
        embed = ConvPatchEmbed if cfg.patch_embed == "conv" else PatchEmbed
        self.patch_embed = embed(cfg.img_size, cfg.patch_size, cfg.enc_embed_dim)
        rows, cols = cfg.grid
        freq = rope_frequency(cfg.pos_embed)
        self.rope = RoPE2D(freq) if freq > 0 else None
        if self.rope is None:
            self.register_buffer("enc_pos_embed", torch.from_numpy(sincos_2d(cfg.enc_embed_dim, rows, cols)))
            self.register_buffer("dec_pos_embed", torch.from_numpy(sincos_2d(cfg.dec_embed_dim, rows, cols)))
        else:
            self.enc_pos_embed = self.dec_pos_embed = None
        kw = dict(adapter_dim=cfg.adapter_dim, adapter_scale=cfg.adapter_scale)
        self.enc_blocks = nn.ModuleList(
            [Block(cfg.enc_embed_dim, cfg.enc_num_heads, cfg.mlp_ratio, self.rope, **kw) for _ in range(cfg.enc_depth)]
        )
        self.enc_norm = layer_norm(cfg.enc_embed_dim)
        self.decoder_embed = nn.Linear(cfg.enc_embed_dim, cfg.dec_embed_dim)
        self.dec_blocks = nn.ModuleList(
            [
                DecoderBlock(cfg.dec_embed_dim, cfg.dec_num_heads, cfg.mlp_ratio, self.rope, cfg.norm_im2_in_dec, **kw)
                for _ in range(cfg.dec_depth)
            ]
        )
        self.dec_norm = layer_norm(cfg.dec_embed_dim)
        self.head = LinearHead(cfg.dec_embed_dim, cfg.proj_dim)
        if cfg.rpev_head == "pooled":
            self.rpev_head = PooledRPEVHead(cfg.num_patches, cfg.proj_dim, cfg.rpev_hidden)
        else:
            self.rpev_head = RPEVHead(cfg.binocular_dim, cfg.rpev_hidden)
        if cfg.croco_head:
            self.mask_token = nn.Parameter(torch.zeros(1, 1, cfg.dec_embed_dim))
            self.prediction_head = nn.Linear(cfg.dec_embed_dim, cfg.patch_size**2 * 3)
        self.apply(_init_weights)
        if cfg.croco_head:
            nn.init.normal_(self.mask_token, std=0.02)
        self.rpev_head.reset_parameters()  # R starts at the identity
        for m in self.modules():
            if isinstance(m, Adapter):
                m.reset_parameters()  # fresh adapters change nothing

    # ----------------------------------------------------------------------------- building blocks
    @staticmethod
    def preprocess(img: torch.Tensor) -> torch.Tensor:
        """uint8 (B, S, S, 3) or float (B, 3, S, S) in [0, 1] -> ImageNet-normalised float (B, 3, S, S)."""
        if img.dtype == torch.uint8:
            img = img.permute(0, 3, 1, 2).float() / 255.0
        mean = torch.tensor(IMAGENET_MEAN, device=img.device, dtype=img.dtype)[None, :, None, None]
        std = torch.tensor(IMAGENET_STD, device=img.device, dtype=img.dtype)[None, :, None, None]
        return (img - mean) / std

    def encode(self, img: torch.Tensor, keep: torch.Tensor | None = None) -> Tokens:
        """E: normalised images (B, 3, S, S) -> Tokens. ``keep`` (B, N) bool keeps only those tokens (CroCo's
        masking: every row must keep the same number)."""
        x, pos = self.patch_embed(img)
        if self.enc_pos_embed is not None:
            x = x + self.enc_pos_embed[None]
        if keep is not None:
            B, N, C = x.shape
            x = x[keep].reshape(B, -1, C)
            pos = pos[keep].reshape(B, -1, 2)
        for blk in self.enc_blocks:
            x = blk(x, pos)
        return Tokens(self.enc_norm(x), pos)

    def _goal_side(self, goal: Tokens) -> torch.Tensor:
        y = self.decoder_embed(goal.x)
        return y if self.dec_pos_embed is None else y + self.dec_pos_embed[None]

    def goal_memory(self, goal: torch.Tensor | Tokens) -> GoalMemory:
        """A goal image (normalised, (B, 3, S, S)) or its tokens -> ``GoalMemory`` for ``binocular`` / ``rpev``:
        the per-step work of the goal done once (the encoder, and each decoder block's keys and values)."""
        tokens = goal if isinstance(goal, Tokens) else self.encode(goal)
        y = self._goal_side(tokens)
        return GoalMemory(tokens, tuple(blk.memory(y, tokens.pos) for blk in self.dec_blocks))

    def decode(self, obs: Tokens, goal: Tokens | GoalMemory, keep: torch.Tensor | None = None) -> torch.Tensor:
        """D: (B, N, C_dec) observation tokens after attending to the goal tokens (or a ``GoalMemory``). With
        ``keep`` (CroCo), the observation's masked tokens are ``mask_token``."""
        x = self.decoder_embed(obs.x)
        if isinstance(goal, GoalMemory):
            y, kvs = None, goal.kv
        else:
            y, kvs = self._goal_side(goal), (None,) * len(self.dec_blocks)
        xpos = obs.pos
        if keep is not None:
            B, N = keep.shape
            full = self.mask_token.expand(B, N, -1).clone().to(x.dtype)
            full[keep] = x.reshape(-1, x.shape[-1])
            x = full
            xpos = patch_positions(B, *self.config.grid, device=x.device)
        if self.dec_pos_embed is not None:
            x = x + self.dec_pos_embed[None]
        ypos = None if y is None else goal.pos
        for blk, kv in zip(self.dec_blocks, kvs):
            x = blk(x, y, xpos, ypos, kv)
        return self.dec_norm(x)

    # ------------------------------------------------------------------------------------ the model
    def binocular(self, obs_img: torch.Tensor, goal: torch.Tensor | Tokens | GoalMemory) -> torch.Tensor:
        """b: normalised observation images (B, 3, S, S) and goal images, their cached ``Tokens`` or their
        ``GoalMemory`` -> (B, N * proj_dim)."""
        if not isinstance(goal, (Tokens, GoalMemory)):
            goal = self.encode(goal)
        return self.head(self.decode(self.encode(obs_img), goal))

    def rpev(self, obs_img: torch.Tensor, goal: torch.Tensor | Tokens | GoalMemory) -> RPEVOut:
        return self.rpev_head(self.binocular(obs_img, goal))

    def rpev_rows(self, obs_img: torch.Tensor, goal: GoalMemory) -> list[RPEVOut]:
        """One RPEV per row of a batch of observations (B, 3, S, S) and their own goals (``stack_memories``
        of B goal memories), each as ``rpev(obs_img[i:i+1], goal_i)`` computes it: the encoder, the decoder
        and g run on the batch, where every linear sees B * N token rows; the RPEV head runs row by row,
        because its linears see one row a pair and a matrix-vector product rounds differently from a
        matrix product. Whether the batched part rounds as one-by-one calls is the kernels' business
        (``ans_debit.runs.batching`` checks it on the machine before trusting it)."""
        rep = self.binocular(obs_img, goal)
        return [self.rpev_head(rep[i : i + 1]) for i in range(rep.shape[0])]

    def rpev_pairs(self, images: torch.Tensor, obs_idx: torch.Tensor, goal_idx: torch.Tensor) -> RPEVOut:
        """In-batch pair reuse: normalised views (V, 3, S, S), each encoded once, and P pairs of them (indices
        (P,) into the views: observation ``obs_idx[p]``, goal ``goal_idx[p]``) -> the RPEV of every pair.
        The encoder's cost is shared by every pair a view takes part in; the decoder and the head run per
        pair. Equal to ``rpev(images[obs_idx], images[goal_idx])``."""
        tokens = self.encode(images)
        obs = Tokens(tokens.x[obs_idx], tokens.pos[obs_idx])
        goal = Tokens(tokens.x[goal_idx], tokens.pos[goal_idx])
        return self.rpev_head(self.head(self.decode(obs, goal)))

    def forward(
        self,
        obs_img: torch.Tensor,
        goal: torch.Tensor | Tokens | None = None,
        keep: torch.Tensor | None = None,
        pairs: tuple[torch.Tensor, torch.Tensor] | None = None,
    ):
        """RPEV of (observation, goal); with ``keep``, CroCo's completion of the masked observation instead;
        with ``pairs`` (obs_idx, goal_idx), ``rpev_pairs`` of the views ``obs_img`` (one entry point, so that
        DistributedDataParallel sees every use)."""
        if pairs is not None:
            return self.rpev_pairs(obs_img, *pairs)
        if keep is not None:
            return self.croco(obs_img, goal, keep)
        return self.rpev(obs_img, goal)

    def croco(self, img1: torch.Tensor, img2: torch.Tensor, keep: torch.Tensor) -> torch.Tensor:
        """Cross-view completion: the first images with only ``keep`` (B, N) of their patches visible, the
        second images whole -> predicted pixels (B, N, 16 * 16 * 3) of every patch of the first."""
        if not self.config.croco_head:
            raise ValueError("this model has no CroCo head; build it with croco_head=True")
        dec = self.decode(self.encode(img1, keep), self.encode(img2), keep)
        return self.prediction_head(dec)

    def last_cross_attention(self, enable: bool = True) -> None:
        """Keep the last decoder layer's cross-attention weights (``attention_map``) on each call."""
        self.dec_blocks[-1].cross_attn.keep_attention = enable

    def attention_map(self) -> torch.Tensor | None:
        """(B, N_obs, N_goal): the last decoder layer's cross-attention of the last call, mean over heads."""
        w = self.dec_blocks[-1].cross_attn.attention
        return None if w is None else w.mean(1)

    # ------------------------------------------------------------------------------------- counts
    def parameter_groups(self) -> dict[str, int]:
        """Parameter counts: ``binocular`` (E, D and g), ``rpev_head``, ``croco_head``, ``adapters``."""
        out = {"binocular": 0, "rpev_head": 0, "croco_head": 0, "adapters": 0}
        for name, p in self.named_parameters():
            if ".adapter." in name:
                out["adapters"] += p.numel()
            elif name.startswith("rpev_head."):
                out["rpev_head"] += p.numel()
            elif name.startswith(("mask_token", "prediction_head.")):
                out["croco_head"] += p.numel()
            else:
                out["binocular"] += p.numel()
        return out


def _init_weights(m: nn.Module) -> None:
    """As CroCo: xavier-uniform linear weights (the patch embedding's too, flattened), zero biases, unit
    LayerNorms."""
    if isinstance(m, nn.Linear):
        nn.init.xavier_uniform_(m.weight)
        if m.bias is not None:
            nn.init.zeros_(m.bias)
    elif isinstance(m, nn.LayerNorm):
        nn.init.ones_(m.weight)
        nn.init.zeros_(m.bias)
    elif isinstance(m, nn.Conv2d):
        nn.init.xavier_uniform_(m.weight.data.view(m.weight.shape[0], -1))
        if m.bias is not None:
            nn.init.zeros_(m.bias)
