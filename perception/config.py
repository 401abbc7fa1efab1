"""One config dataclass describes a DEBiT / CroCo model; the named variants.

The paper's variants (DEBiT, Bono et al. 2024, table 1; the public release's configs): images of 112 x 112
in patches of 16 (7 x 7 = 49 tokens an image), cosine position embeddings, MLP ratio 4, LayerNorm eps 1e-6,
the projection g to 64 values per patch (49 x 64 = 3136).

=========  ===============  ===============  ====================
variant    encoder L/H/d    decoder L/H/d    binocular params
=========  ===============  ===============  ====================
debit-l    12 / 12 / 768    8 / 16 / 512     120M
debit-b    12 / 6 / 384     8 / 16 / 512     55M
debit-s    12 / 6 / 384     2 / 8 / 256      24M
debit-t    8 / 6 / 384      2 / 8 / 256      17M
=========  ===============  ===============  ====================

and two made for training on two CPU cores (this project's, not the paper's; their RPEV heads are
narrower too: 512 and 256 hidden units instead of 1024):

=========  ===============  ===============  ====================
debit-n    6 / 4 / 192      2 / 4 / 192      4.1M (nano)
debit-p    4 / 3 / 96       1 / 3 / 96       0.7M (pico)
=========  ===============  ===============  ====================

``ans-debit perception describe --variant NAME --json`` prints a variant's sizes and parameter counts.
"""

from __future__ import annotations

from dataclasses import dataclass, replace


@dataclass(frozen=True)
class DebitConfig:
    """A binocular model: Siamese ViT encoder, cross-attention decoder, the per-patch projection g, and the
    RPEV head; optionally CroCo's pre-training parts (mask token and reconstruction head)."""

    variant: str = "debit-t"
    """Name of the variant this config started from (informative)."""
    img_size: int = 112
    """Input images are img_size x img_size pixels."""
    patch_size: int = 16
    patch_embed: str = "linear"
    """linear (one patch_size x patch_size stride-patch_size convolution: ViT's, CroCo's, DEBiT's) or conv (a
    stem of 3 x 3 stride-2 convolutions with GELUs, then a 1 x 1 one: Xiao et al. 2021, "Early convolutions
    help transformers see better"; patch_size must be a power of 2)."""
    enc_embed_dim: int = 384
    enc_depth: int = 8
    enc_num_heads: int = 6
    dec_embed_dim: int = 256
    dec_depth: int = 2
    dec_num_heads: int = 8
    mlp_ratio: float = 4.0
    pos_embed: str = "cosine"
    """cosine (fixed 2-D sin-cos tables added to the tokens) or RoPE100 (2-D rotary, frequency 100)."""
    norm_im2_in_dec: bool = True
    """Normalise the goal tokens before the decoder's cross-attention (CroCo's norm_y)."""
    proj_dim: int = 64
    """g: values per patch of the binocular representation (DEBiT: 64; 49 x 64 = 3136)."""
    rpev_hidden: int = 1024
    """Width of the RPEV head's hidden layer."""
    rpev_head: str = "flat"
    """flat: the 3,136 flattened features into one wide layer (the first heads of this project); pooled: a
    small MLP shared by the patches, pooled (mean and max) into the hidden layer, plus a co-visibility logit
    per observation patch (``perception.model``)."""
    croco_head: bool = False
    """Add CroCo's pre-training parts: the mask token and the reconstruction head (16 x 16 x 3 per patch)."""
    adapter_dim: int = 0
    """AdaptFormer bottleneck width in every block (0: no adapters)."""
    adapter_scale: float = 0.1
    """Scale of the adapters' output."""

    @property
    def grid(self) -> tuple[int, int]:
        n = self.img_size // self.patch_size
        return (n, n)

    @property
    def num_patches(self) -> int:
        return self.grid[0] * self.grid[1]

    @property
    def binocular_dim(self) -> int:
        """Size of the flattened binocular representation (patches x proj_dim)."""
        return self.num_patches * self.proj_dim

    def check(self) -> DebitConfig:
        """Raise ``ValueError`` naming the first inconsistent field."""
        if self.img_size % self.patch_size:
            raise ValueError(f"img_size {self.img_size} is not a multiple of patch_size {self.patch_size}")
        for name, dim, heads in (
            ("enc", self.enc_embed_dim, self.enc_num_heads),
            ("dec", self.dec_embed_dim, self.dec_num_heads),
        ):
            if heads < 1 or dim % heads:
                raise ValueError(f"{name}_embed_dim {dim} is not a multiple of {name}_num_heads {heads}")
            if self.pos_embed == "cosine" and dim % 4:
                raise ValueError(f"{name}_embed_dim {dim} must be a multiple of 4 for 2-D sin-cos embeddings")
            if self.pos_embed.startswith("RoPE") and (dim // heads) % 4:
                raise ValueError(f"{name} head dimension {dim // heads} must be a multiple of 4 for 2-D RoPE")
        if self.rpev_head not in ("flat", "pooled"):
            raise ValueError(f"rpev_head '{self.rpev_head}' is neither flat nor pooled")
        if not (self.pos_embed == "cosine" or rope_frequency(self.pos_embed) > 0):
            raise ValueError(f"pos_embed '{self.pos_embed}' is neither cosine nor RoPE<frequency> (e.g. RoPE100)")
        if self.patch_embed not in ("linear", "conv"):
            raise ValueError(f"patch_embed '{self.patch_embed}' is neither linear nor conv")
        if self.patch_embed == "conv" and (self.patch_size < 2 or self.patch_size & (self.patch_size - 1)):
            raise ValueError(f"a conv patch embedding needs a power-of-2 patch_size, not {self.patch_size}")
        if min(self.enc_depth, self.dec_depth, self.proj_dim, self.rpev_hidden) < 1 or self.adapter_dim < 0:
            raise ValueError("depths, proj_dim and rpev_hidden must be at least 1 and adapter_dim at least 0")
        return self


def rope_frequency(pos_embed: str) -> float:
    """100.0 for 'RoPE100'; 0 when the string is not RoPE<number>."""
    if not pos_embed.startswith("RoPE"):
        return 0.0
    try:
        return float(pos_embed[4:])
    except ValueError:
        return 0.0


def _v(name, ed, edep, eh, dd, ddep, dh) -> DebitConfig:
    return DebitConfig(
        variant=name,
        enc_embed_dim=ed,
        enc_depth=edep,
        enc_num_heads=eh,
        dec_embed_dim=dd,
        dec_depth=ddep,
        dec_num_heads=dh,
    )


VARIANTS: dict[str, DebitConfig] = {
    "debit-l": _v("debit-l", 768, 12, 12, 512, 8, 16),
    "debit-b": _v("debit-b", 384, 12, 6, 512, 8, 16),
    "debit-s": _v("debit-s", 384, 12, 6, 256, 2, 8),
    "debit-t": _v("debit-t", 384, 8, 6, 256, 2, 8),
    "debit-n": replace(_v("debit-n", 192, 6, 4, 192, 2, 4), rpev_hidden=512),
    "debit-p": replace(_v("debit-p", 96, 4, 3, 96, 1, 3), rpev_hidden=256),
}
PAPER_PARAMS = {"debit-l": 120e6, "debit-b": 55e6, "debit-s": 24e6, "debit-t": 17e6}
"""Binocular parameter counts the paper reports."""


def variant(name: str, **overrides) -> DebitConfig:
    """The config of a named variant, with field overrides."""
    key = name.lower()
    if key not in VARIANTS:
        raise ValueError(f"unknown variant '{name}'; choose one of {', '.join(VARIANTS)}")
    return replace(VARIANTS[key], **overrides).check()
