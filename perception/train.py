"""Training the binocular model: CroCo pre-training and RPEV fine-tuning (DEBiT's order), in reading order:
config, losses, learning rate, one step, the train state that makes a run resume exactly.

The loops take plain iterators of batches (``perception`` never depends on the simulator; the samplers
that render pairs live in ``ans_debit.training.encoder``). A batch is a dict of tensors:

- CroCo: ``img1``, ``img2`` (B, 3, S, S) ImageNet-normalised, two views of a scene with a large overlap;
  ``keep`` (B, N) bool, the patches of ``img1`` left visible (``mask_ratio`` of them are masked).
- RPEV: ``obs``, ``goal`` (B, 3, S, S) and the labels ``t`` (B, 3), ``R`` (B, 3, 3), ``v`` (B,), and
  ``covis`` (B, N): which observation patches are seen in the goal image (for ``covis_weight``), and
  ``corr`` (B, N) int: the goal patch each observation patch's centre lands in, -1 for none (for
  ``corr_weight``); optionally ``w`` (B,), the pairs' loss weights.
- RPEV with in-batch pair reuse: ``views`` (V, 3, S, S) instead of ``obs`` and ``goal``, and ``obs_idx``,
  ``goal_idx`` (B,) into them (``perception.model.Binocular.rpev_pairs``: each view encoded once).

Losses.
- CroCo (cross-view completion): the predicted pixels of the masked patches of ``img1`` against the
  patches themselves, each target patch normalised by its own mean and standard deviation
  ("norm_pix_loss"), mean squared error over the masked patches only.
- RPEV (DEBiT): |v - v*| + 1[v* > tau] (|t - t*|_1 + |R - R*|_1), averaged over the batch, plus
  ``rot_reg`` times the mean squared distance between the head's raw 3 x 3 output and its projection on
  SO(3) (keeps the raw output close to a rotation), plus (ours, with the pooled head) ``covis_weight``
  times the binary cross-entropy of the per-patch co-visibility logits, plus ``corr_weight`` times the
  cross-entropy of the last decoder layer's cross-attention (mean over heads) against the corresponding
  goal patch, over the observation patches that have one (supervised attention, as coarse matchers train
  theirs). With ``freeze_encoder`` the encoder gets no gradient. With ``balance_range`` > 0 the pose terms
  of the pairs with v* > tau are weighted over bins of their true range (``range_weights``), so that the
  few far pairs are not drowned by the many near ones (a detector trained on the pairs as drawn places far
  goals too near).

Optimisation: AdamW (betas 0.9, 0.95) with weight decay on matrices only, linear warm-up for
``warmup_steps`` then cosine decay to ``min_lr``, gradient clipping at ``grad_clip``.

Exact resume. Every random draw of step k comes from (seed, k) (the sampler's and the masks'), so a run's
state is the model, the optimiser and the step: ``save_state`` / ``load_state`` write and read them as
safetensors plus a JSON file. A run stopped at step k and resumed gives the same weights as one that did
not stop.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import torch


@dataclass(frozen=True)
class TrainConfig:
    """One training run (``ans-debit train croco|rpev``)."""

    task: str = "rpev"
    """croco (cross-view completion) or rpev (relative pose and visibility)."""
    variant: str = "debit-n"
    """Model variant (``perception.config.VARIANTS``) when not starting from a checkpoint."""
    init: str | None = None
    """Start from this checkpoint (e.g. the CroCo run's, for RPEV); None: from scratch."""
    steps: int = 2000
    batch_size: int = 16
    lr: float = 3e-4
    """Peak learning rate."""
    head_lr_scale: float = 1.0
    """The RPEV head's learning rate is ``lr`` times this. Its 3,136 x 1,024 input layer feeds a linear
    output, so under Adam (every weight moves by about lr per step) the predicted v of every pair moved
    together: held-out v MAE 0.18, 0.34, 0.22 in three evaluations at lr 1e-4; with 0.1, 0.16-0.21."""
    min_lr: float = 1e-5
    warmup_steps: int = 100
    weight_decay: float = 0.05
    grad_clip: float = 1.0
    mask_ratio: float = 0.9
    """CroCo: fraction of the first view's patches that are masked."""
    tau: float = 0.1
    """RPEV: the pose terms count for pairs with v* > tau."""
    rot_reg: float = 0.01
    """RPEV: weight of the rotation regulariser."""
    rpev_head: str = "flat"
    """RPEV: the head (``perception.config.DebitConfig.rpev_head``); a checkpoint with another head gets a
    fresh one of this kind."""
    covis_weight: float = 0.0
    """RPEV: weight of the per-patch co-visibility loss (needs the pooled head)."""
    corr_weight: float = 0.0
    """RPEV: weight of the cross-attention correspondence loss."""
    balance_range: float = 0.0
    """RPEV: the pose terms' weights count the pairs with v* > tau as if this share of them were drawn evenly
    over the bins of true range (``range_weights``); 0: as drawn."""
    freeze_encoder: bool = False
    seed: int = 0
    eval_every: int = 200
    """Held-out evaluation every this many steps (and at the end)."""
    ckpt_every: int = 100
    """Save the train state every this many steps."""
    snapshot_every: int = 0
    """Also keep the model every this many steps (``snapshots/step-NNNNNNN.safetensors`` with its card data:
    steps, pairs seen, training seconds), to score a run at several budgets afterwards; 0: never."""
    patch_embed: str = "linear"
    """From scratch: the patch embedding (``perception.config.DebitConfig.patch_embed``: linear or conv)."""
    device: str = "cpu"
    threads: int = 0
    """torch threads (0: torch's default)."""

    def check(self) -> TrainConfig:
        if self.task not in ("croco", "rpev"):
            raise ValueError(f"task '{self.task}' is neither croco nor rpev")
        for name in ("steps", "batch_size", "eval_every", "ckpt_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be at least 1, not {getattr(self, name)}")
        if self.snapshot_every < 0:
            raise ValueError(f"snapshot_every must be at least 0, not {self.snapshot_every}")
        if self.patch_embed not in ("linear", "conv"):
            raise ValueError(f"patch_embed '{self.patch_embed}' is neither linear nor conv")
        if not 0.0 < self.mask_ratio < 1.0:
            raise ValueError(f"mask_ratio {self.mask_ratio} is outside (0, 1)")
        if self.rpev_head not in ("flat", "pooled"):
            raise ValueError(f"rpev_head '{self.rpev_head}' is neither flat nor pooled")
        if self.covis_weight < 0 or (self.covis_weight > 0 and self.rpev_head != "pooled"):
            raise ValueError("covis_weight must be at least 0, and needs the pooled head (--rpev-head pooled)")
        if self.corr_weight < 0:
            raise ValueError(f"corr_weight must be at least 0, not {self.corr_weight}")
        if not 0.0 <= self.balance_range <= 1.0:
            raise ValueError(f"balance_range must be in [0, 1], not {self.balance_range}")
        if not self.head_lr_scale > 0:
            raise ValueError(f"head_lr_scale must be positive, not {self.head_lr_scale}")
        if not (self.lr > 0 and 0 <= self.min_lr <= self.lr):
            raise ValueError("the learning rates need 0 <= min_lr <= lr and lr > 0")
        return self


# ---------------------------------------------------------------------------------------- losses
def patchify(img: torch.Tensor, p: int) -> torch.Tensor:
    """(B, 3, S, S) -> (B, N, p * p * 3), row-major patches, each patch's pixels (row, col, channel)."""
    B, C, H, W = img.shape
    x = img.reshape(B, C, H // p, p, W // p, p)
    return torch.einsum("nchpwq->nhwpqc", x).reshape(B, (H // p) * (W // p), p * p * C)


def croco_loss(pred: torch.Tensor, img1: torch.Tensor, keep: torch.Tensor, p: int = 16) -> torch.Tensor:
    """Masked, per-patch normalised MSE (module docstring). pred (B, N, p*p*3), keep (B, N)."""
    target = patchify(img1, p)
    mean = target.mean(-1, keepdim=True)
    var = target.var(-1, keepdim=True)
    target = (target - mean) / (var + 1e-6) ** 0.5
    per_patch = ((pred - target) ** 2).mean(-1)
    masked = (~keep).float()
    return (per_patch * masked).sum() / masked.sum().clamp(min=1.0)


def range_weights(t: torch.Tensor, v: torch.Tensor, tau: float, share: float) -> torch.Tensor:
    """(B,) weights of the pose terms: among the pairs with v* > tau, a pair whose true range ||t*|| falls
    in bin b (``perception.rpev_metrics.RANGE_BINS_M``) weighs q_b / p_b, with p_b the bin's share of those
    pairs and q_b = (1 - share) p_b + share / (non-empty bins); they average 1 over those pairs. The other
    pairs weigh 1 (the gate drops their pose terms anyway)."""
    from .rpev_metrics import RANGE_BINS_M

    gate = v > tau
    w = torch.ones_like(v)
    n = int(gate.sum())
    if share <= 0 or n == 0:
        return w
    edges = torch.tensor(RANGE_BINS_M, dtype=t.dtype, device=t.device)
    bins = torch.bucketize(t.norm(dim=-1), edges, right=True)[gate]
    p = torch.bincount(bins, minlength=len(RANGE_BINS_M) + 1).to(v.dtype) / n
    q = (1.0 - share) * p + share * (p > 0).to(v.dtype) / int((p > 0).sum())
    w[gate] = (q / torch.where(p > 0, p, torch.ones_like(p)))[bins]
    return w


def rpev_loss(
    out,
    t: torch.Tensor,
    R: torch.Tensor,
    v: torch.Tensor,
    tau: float,
    rot_reg: float,
    covis: torch.Tensor | None = None,
    covis_weight: float = 0.0,
    attention: torch.Tensor | None = None,
    corr: torch.Tensor | None = None,
    corr_weight: float = 0.0,
    w: torch.Tensor | None = None,
    balance_range: float = 0.0,
):
    """(total, parts) for a batch (module docstring); ``out`` is a ``perception.model.RPEVOut``. ``w`` (B,):
    the pairs' weights (mean 1; None: all 1), for every term; ``balance_range``: the pose terms' range
    weights (``range_weights``) on top."""
    w = torch.ones_like(v) if w is None else w
    gate = (v > tau).float()
    w_pose = w * gate * range_weights(t, v, tau, balance_range)
    l_v = (w * (out.v - v).abs()).mean()
    l_t = (w_pose * (out.t - t).abs().sum(-1)).mean()
    l_R = (w_pose * (out.R - R).abs().sum((-1, -2))).mean()
    l_reg = ((out.R_raw - out.R.detach()) ** 2).sum((-1, -2)).mean()
    total = l_v + l_t + l_R + rot_reg * l_reg
    parts = {"v": l_v, "t": l_t, "R": l_R, "reg": l_reg}
    if covis_weight > 0:
        if out.covis is None or covis is None:
            raise ValueError("the co-visibility loss needs the pooled head's logits and covis labels")
        l_c = torch.nn.functional.binary_cross_entropy_with_logits(out.covis, covis, weight=w[:, None])
        total = total + covis_weight * l_c
        parts["covis"] = l_c
    if corr_weight > 0:
        if attention is None or corr is None:
            raise ValueError("the correspondence loss needs the cross-attention weights and corr labels")
        l_m = correspondence_loss(attention, corr, w)
        total = total + corr_weight * l_m
        parts["corr"] = l_m
    return total, {k: float(x.detach()) for k, x in parts.items()}


def correspondence_loss(attention: torch.Tensor, corr: torch.Tensor, w: torch.Tensor | None = None) -> torch.Tensor:
    """Mean of -log attention[b, i, corr[b, i]] over the observation patches i with a corresponding goal
    patch (corr >= 0), weighted by the pair weights ``w`` (B,) if given; ``attention`` (B, N_obs, N_goal) rows
    sum to 1. 0 when no patch has one."""
    valid = (corr >= 0).float()
    if w is not None:
        valid = valid * w[:, None]
    if not bool((valid > 0).any()):
        return attention.sum() * 0.0
    picked = attention.gather(-1, corr.clamp(min=0).long().unsqueeze(-1)).squeeze(-1)
    return -(picked.clamp(min=1e-8).log() * valid).sum() / valid.sum()


# ----------------------------------------------------------------------------------- optimisation
def get_lr(step: int, cfg: TrainConfig) -> float:
    """Linear warm-up to ``lr`` over ``warmup_steps``, then cosine decay to ``min_lr`` at ``steps``."""
    if step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / cfg.warmup_steps
    frac = min(1.0, (step - cfg.warmup_steps) / max(1, cfg.steps - cfg.warmup_steps))
    return cfg.min_lr + 0.5 * (cfg.lr - cfg.min_lr) * (1.0 + math.cos(math.pi * frac))


def make_optimizer(model: torch.nn.Module, cfg: TrainConfig) -> torch.optim.AdamW:
    """AdamW with weight decay on matrices only; the RPEV head's groups carry ``lr_scale`` =
    ``head_lr_scale``."""
    groups: dict[tuple[bool, bool], list] = {}
    for name, p in model.named_parameters():
        if not p.requires_grad:
            continue
        decay = p.ndim >= 2 and "pos_embed" not in name and "mask_token" not in name
        groups.setdefault((decay, name.startswith("rpev_head.")), []).append(p)
    out = []
    for (decay, head), params in sorted(groups.items()):
        scale = cfg.head_lr_scale if head else 1.0
        out.append({"params": params, "weight_decay": cfg.weight_decay if decay else 0.0, "lr_scale": scale})
    return torch.optim.AdamW(out, lr=cfg.lr, betas=(0.9, 0.95))


def freeze(model, cfg: TrainConfig) -> None:
    """With ``freeze_encoder``: no gradient for the patch embedding and the encoder blocks and norm."""
    if cfg.freeze_encoder:
        for name, p in model.named_parameters():
            if name.startswith(("patch_embed.", "enc_blocks.", "enc_norm.")) and ".adapter." not in name:
                p.requires_grad_(False)


def train_step(model, opt, batch: dict, step: int, cfg: TrainConfig, patch_size: int = 16) -> dict:
    """One optimisation step (``model`` may be wrapped in DistributedDataParallel); returns the loss and its
    parts."""
    for g in opt.param_groups:
        g["lr"] = get_lr(step, cfg) * g.get("lr_scale", 1.0)
    model.train()
    if cfg.task == "croco":
        pred = model(batch["img1"], batch["img2"], batch["keep"])
        loss = croco_loss(pred, batch["img1"], batch["keep"], patch_size)
        parts = {}
    else:
        inner = getattr(model, "module", model)  # DistributedDataParallel wraps the model
        if cfg.corr_weight > 0:
            inner.last_cross_attention(True)
        if "views" in batch:  # in-batch pair reuse (ans_debit.training.encoder.group_batch)
            out = model(batch["views"], pairs=(batch["obs_idx"], batch["goal_idx"]))
        else:
            out = model(batch["obs"], batch["goal"])
        loss, parts = rpev_loss(
            out,
            batch["t"],
            batch["R"],
            batch["v"],
            cfg.tau,
            cfg.rot_reg,
            batch.get("covis"),
            cfg.covis_weight,
            inner.attention_map() if cfg.corr_weight > 0 else None,
            batch.get("corr"),
            cfg.corr_weight,
            batch.get("w"),
            cfg.balance_range,
        )
    opt.zero_grad(set_to_none=True)
    loss.backward()
    grad_norm = torch.nn.utils.clip_grad_norm_([p for p in model.parameters() if p.requires_grad], cfg.grad_clip)
    opt.step()
    return {"loss": float(loss.detach()), "grad_norm": float(grad_norm), "lr": get_lr(step, cfg), **parts}


# ---------------------------------------------------------------------------------- train state
def save_state(path: Path, model, opt, step: int, extra: dict | None = None) -> None:
    """Model and optimiser tensors in ``path`` (safetensors), the rest in ``path``.json; atomic."""
    from safetensors.torch import save_file

    tensors = {f"model.{k}": v.detach().contiguous() for k, v in model.state_dict().items()}
    sd = opt.state_dict()
    scalars = {}
    for idx, st in sd["state"].items():
        for k, v in st.items():
            if torch.is_tensor(v):
                tensors[f"opt.{idx}.{k}"] = v.detach().contiguous().clone()
            else:
                scalars[f"{idx}.{k}"] = v
    meta = {"step": step, "param_groups": sd["param_groups"], "opt_scalars": scalars, **(extra or {})}
    tmp = path.with_name(path.name + ".tmp")
    save_file(tensors, str(tmp))
    tmpj = path.with_name(path.name + ".json.tmp")
    tmpj.write_text(json.dumps(meta))
    tmp.replace(path)
    tmpj.replace(path.with_name(path.name + ".json"))


def load_state(path: Path, model, opt) -> dict:
    """Restore ``model`` and ``opt`` from ``save_state``'s files; returns the JSON metadata."""
    from safetensors.torch import load_file

    tensors = load_file(str(path))
    meta = json.loads(path.with_name(path.name + ".json").read_text())
    model.load_state_dict({k[6:]: v for k, v in tensors.items() if k.startswith("model.")})
    state: dict = {}
    for k, v in tensors.items():
        if k.startswith("opt."):
            _, idx, name = k.split(".", 2)
            state.setdefault(int(idx), {})[name] = v
    for k, v in meta["opt_scalars"].items():
        idx, name = k.split(".", 1)
        state.setdefault(int(idx), {})[name] = v
    opt.load_state_dict({"state": state, "param_groups": meta["param_groups"]})
    return meta
