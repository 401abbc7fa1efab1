"""The depth-free mapper (``--mapper learned``): one RGB frame to the egocentric (obstacle, explored) patch.

Two designs, trained by ``ans-debit train mapper`` against the depth projection of rendered frames
(``mapping.projection``, the label source) and compared by ``ans-debit eval mapper``:

- ``ans``: Active Neural SLAM's Neural SLAM mapper (REFERENCE section 6). A ResNet-18-style encoder trained
  from scratch (``width`` channels in its first stage, 64 in ResNet-18; 2 basic blocks per stage, strides
  1, 2, 2, 2) on the frame resized to ``input_px``; a 1 x 1 convolution to 64 channels, flatten, a fully
  connected bottleneck (``fc_dim``, dropout 0.5), a fully connected layer to 64 x 8 x 8, three transposed
  convolutions (k 4, s 2, p 1; 64 -> 32 -> 16 -> 2) and a sigmoid: the 2 x 64 x 64 patch directly.
  Loss: binary cross-entropy against the label patch (``--label``: the depth projection or the true
  occupancy, ``ans_debit.sim.occupancy_labels``), optionally focal and with the obstacle cells weighted
  (``--loss``, ``--obstacle-weight``).
- ``bev``: the same encoder; its stride 4, 8 and 16 features, each reduced to ``bev_channels`` by a 1 x 1
  convolution and summed at stride 4 (upsampled bilinearly), are looked up for every cell of the patch at
  the pixel where the camera's known geometry (intrinsics, height, pitch) puts that cell's ground point
  and the points ``BEV_HEIGHTS_M`` above it (bilinear; outside the image: zeros, with a mask channel per
  height saying so). The ground-plane stack goes through a 1 x 1 convolution to 32 channels and three 3 x 3
  ones at the patch's resolution (dilated 1, 2 and 4: a 15-cell field) to the 2 logits: spatial
  structure is kept from the image to the patch instead of passing through a fully connected bottleneck.
  Loss as ans.
- ``depth``: a monocular depth network followed by the existing projection. The same encoder with a U-Net
  decoder (skip connections from every stage) predicts log-depth at half the input resolution, upsampled
  (bilinear) to the camera's; ``project_depth`` with the camera's intrinsics and height then makes the patch exactly
  as for the depth sensor. Loss: L1 on log-depth at the camera's resolution over pixels with a reading.

Inputs are uint8 RGB (H, W, 3) of the camera the mapper was trained for (``camera`` in its config: a
checkpoint refuses another camera); nothing else is read. ``preprocess`` keeps the permuted frames'
channels-last layout (a third faster to train on a CPU than NCHW); the residual shortcuts' strided 1 x 1
convolutions are ``perception.blocks.PointwiseConv2d``, which oneDNN's AVX2 kernels differentiate right in
that layout (``ans-debit check gradients``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from perception.blocks import PointwiseConv2d

from .projection import EgoMap, MapperConfig, project_depth

DESIGNS = ("ans", "depth", "bev")
PATCH_DESIGNS = ("ans", "bev")
"""The designs that predict the patch itself (and learn it from ``train mapper --label``)."""
LOSSES = ("bce", "focal")
BEV_HEIGHTS_M = (0.0, 0.3, 0.6, 0.9, 1.2)
"""bev: the heights above the floor at which each ground cell looks up the image features."""
NCHW_FROM_STAGE = 2
"""At inference (no gradients) the encoder's stages from this one on (stride 16 and 32) run in NCHW: on one
CPU core their 3 x 3 convolutions of 8 x 8 and 4 x 4 maps take about half the time they take channels-last,
and the mapper's step about 12% less CPU time (a micro-benchmark). Training keeps channels-last throughout."""
ROWS_FROM_STAGE = 1
"""``forward_rows``: the encoder's stages from this one on run image by image."""
MEAN = torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1)
STD = torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1)


@dataclass(frozen=True)
class CameraSpec:
    """The camera a mapper was trained for."""

    width_px: int = 112
    height_px: int = 112
    hfov_deg: float = 90.0
    height_m: float = 1.25
    pitch_deg: float = 0.0


@dataclass(frozen=True)
class LearnedMapperConfig:
    """A learned mapper's architecture (module docstring) and the projection it reproduces."""

    design: str = "depth"
    """ans (direct patch prediction, ANS's Neural SLAM mapper), depth (depth network + projection) or bev
    (image features carried to the ground plane by the camera's geometry, then a convolutional head)."""
    width: int = 32
    """Channels of the encoder's first stage (ResNet-18: 64); the stages have 1, 2, 4, 8 times this."""
    input_px: int = 128
    """The frame is resized to input_px x input_px (ANS: 128)."""
    fc_dim: int = 1024
    """ans: the fully connected bottleneck."""
    bev_channels: int = 16
    """bev: feature channels looked up per height (the head sees that many times the heights, plus a mask each)."""
    max_depth_m: float = 10.0
    """depth: predictions are clamped to (0.05, max_depth_m]."""
    camera: CameraSpec = field(default_factory=CameraSpec)
    projection: MapperConfig = field(default_factory=MapperConfig)

    def check(self) -> LearnedMapperConfig:
        if self.design not in DESIGNS:
            raise ValueError(f"unknown mapper design '{self.design}'; choose one of {', '.join(DESIGNS)}")
        if self.width < 4 or self.input_px % 32 or self.input_px < 64:
            raise ValueError("width must be at least 4 and input_px a multiple of 32, at least 64")
        if self.bev_channels < 1:
            raise ValueError("bev_channels must be at least 1")
        if self.design == "ans" and self.projection.vision_range_cells != 64:
            raise ValueError("the ans design predicts 64 x 64 patches (agent.projection.vision_range_cells 64)")
        return self


class BasicBlock(nn.Module):
    def __init__(self, cin: int, cout: int, stride: int):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(cout)
        self.down = None
        if stride != 1 or cin != cout:
            # PointwiseConv2d: oneDNN's AVX2 kernel for strided 1 x 1 convolutions of channels-last inputs gets
            # the weight gradients wrong below 8 input channels (width 4 here); same parameters as nn.Conv2d
            self.down = nn.Sequential(PointwiseConv2d(cin, cout, stride, bias=False), nn.BatchNorm2d(cout))

    def forward(self, x):
        y = F.relu(self.bn1(self.conv1(x)))
        y = self.bn2(self.conv2(y))
        return F.relu(y + (x if self.down is None else self.down(x)))


class Encoder(nn.Module):
    """ResNet-18-style: stem (7 x 7 s 2, max-pool s 2) and four stages of two basic blocks; returns the
    features of the stem and of every stage (strides 4, 4, 8, 16, 32)."""

    def __init__(self, width: int):
        super().__init__()
        w = width
        self.stem = nn.Sequential(nn.Conv2d(3, w, 7, 2, 3, bias=False), nn.BatchNorm2d(w), nn.ReLU(inplace=True))
        self.pool = nn.MaxPool2d(3, 2, 1)
        chans = [w, w, 2 * w, 4 * w, 8 * w]
        self.stages = nn.ModuleList(
            nn.Sequential(
                BasicBlock(chans[i], chans[i + 1], 1 if i == 0 else 2), BasicBlock(chans[i + 1], chans[i + 1], 1)
            )
            for i in range(4)
        )
        self.channels = chans

    def forward(self, x, rows_from: int | None = None):
        """``rows_from``: the stages from this one on run image by image (``LearnedMapper.forward_rows``)."""
        s = self.stem(x)
        feats = [s]
        y = self.pool(s)
        for i, st in enumerate(self.stages):
            if i == NCHW_FROM_STAGE and not torch.is_grad_enabled():
                y = y.contiguous()  # inference: the small deep maps convolve faster in NCHW than channels-last
            if rows_from is not None and i >= rows_from and y.shape[0] > 1:
                y = torch.cat([st(y[j : j + 1]) for j in range(y.shape[0])])
            else:
                y = st(y)
            feats.append(y)
        return feats


class LearnedMapper(nn.Module):
    """Both designs (module docstring); ``forward`` gives the training output (patch logits, or log-depth),
    ``predict`` the egocentric patches of uint8 frames."""

    def __init__(self, config: LearnedMapperConfig):
        super().__init__()
        self.config = config.check()
        self.obstacle_threshold = 0.5
        """``predict``'s obstacle level by default (``mapping.checkpoints.load_mapper`` sets the checkpoint's)."""
        c = self.config
        self.encoder = Encoder(c.width)
        ch = self.encoder.channels
        if c.design == "ans":
            self.squeeze = nn.Sequential(nn.Conv2d(ch[-1], 64, 1), nn.ReLU(inplace=True))
            n = 64 * (c.input_px // 32) ** 2
            self.fc = nn.Sequential(
                nn.Linear(n, c.fc_dim), nn.ReLU(inplace=True), nn.Dropout(0.5), nn.Linear(c.fc_dim, 64 * 8 * 8)
            )
            self.deconv = nn.Sequential(
                nn.ReLU(inplace=True),
                nn.ConvTranspose2d(64, 32, 4, 2, 1),
                nn.ReLU(inplace=True),
                nn.ConvTranspose2d(32, 16, 4, 2, 1),
                nn.ReLU(inplace=True),
                nn.ConvTranspose2d(16, 2, 4, 2, 1),
            )
        elif c.design == "bev":
            b, k = c.bev_channels, len(BEV_HEIGHTS_M)
            self.reduce = nn.ModuleList(nn.Conv2d(ch[i], b, 1) for i in (1, 2, 3))
            self.register_buffer("bev_grid", bev_sampling_grid(c), persistent=False)
            hid = 32

            def block(cin, cout, dil):
                return [
                    nn.Conv2d(cin, cout, 3, 1, dil, dilation=dil, bias=False),
                    nn.BatchNorm2d(cout),
                    nn.ReLU(inplace=True),
                ]

            self.bev_head = nn.Sequential(
                nn.Conv2d(b * k + k, hid, 1, bias=False),
                nn.BatchNorm2d(hid),
                nn.ReLU(inplace=True),
                *block(hid, hid, 1),
                *block(hid, hid, 2),
                *block(hid, hid, 4),
                nn.Conv2d(hid, 2, 1),
            )
        else:
            ups, cin = [], ch[-1]
            for skip in (ch[3], ch[2], ch[1], ch[0]):
                ups.append(
                    nn.Sequential(
                        nn.Conv2d(cin + skip, skip, 3, 1, 1, bias=False),
                        nn.BatchNorm2d(skip),
                        nn.ReLU(inplace=True),
                        nn.Conv2d(skip, skip, 3, 1, 1, bias=False),
                        nn.BatchNorm2d(skip),
                        nn.ReLU(inplace=True),
                    )
                )
                cin = skip
            self.ups = nn.ModuleList(ups)
            self.head = nn.Conv2d(cin, 1, 3, 1, 1)

    def preprocess(self, rgb: torch.Tensor) -> torch.Tensor:
        """uint8 (B, H, W, 3) -> normalised float (B, 3, input_px, input_px)."""
        x = rgb.permute(0, 3, 1, 2).float().div_(255.0)
        s = self.config.input_px
        if x.shape[-2:] != (s, s):
            x = F.interpolate(x, size=(s, s), mode="bilinear", align_corners=False, antialias=True)
        return (x - MEAN.to(x.device)) / STD.to(x.device)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        feats = self.encoder(x)
        if self.config.design == "ans":
            y = self.squeeze(feats[-1]).flatten(1)
            return self.deconv(self.fc(y).view(-1, 64, 8, 8))
        if self.config.design == "bev":
            return self.bev_forward(feats)
        y = feats[-1]
        for up, skip in zip(self.ups, (feats[3], feats[2], feats[1], feats[0])):
            y = F.interpolate(y, size=skip.shape[-2:], mode="bilinear", align_corners=False)
            y = up(torch.cat([y, skip], 1))
        return self.head(y)[:, 0]  # log-depth at half the input resolution

    def forward_rows(self, x: torch.Tensor) -> torch.Tensor:
        """``forward`` of a batch of frames (inference), each row as ``forward(x[i:i+1])`` computes it where the
        batched kernels are batch-invariant: the bev design runs its stem, first stage, lifting and patch
        head on the batch, and the encoder's deeper stages (``ROWS_FROM_STAGE`` on) image by image, as their
        small-map 3 x 3 convolutions take other kernels for a batch (measured: they differ by ~1e-5 on an
        AMD EPYC); the other designs run image by image. ``ans_debit.runs.batching`` checks the result on the
        machine before trusting it."""
        if self.config.design != "bev" or x.shape[0] == 1:
            return torch.cat([self(x[i : i + 1]) for i in range(x.shape[0])])
        return self.bev_forward(self.encoder(x, rows_from=ROWS_FROM_STAGE))

    def bev_forward(self, feats) -> torch.Tensor:
        """bev: patch logits (B, 2, V, V) from the encoder's features (module docstring)."""
        f4 = feats[1]
        y = self.reduce[0](f4)
        for red, f in zip(self.reduce[1:], (feats[2], feats[3])):
            y = y + F.interpolate(red(f), size=f4.shape[-2:], mode="bilinear", align_corners=False)
        B, C = y.shape[:2]
        g = self.bev_grid  # (V, V * K, 2), (x, y) in [-1, 1]; outside the image: -2
        V, K = g.shape[0], len(BEV_HEIGHTS_M)
        s = F.grid_sample(
            y.contiguous(), g.expand(B, *g.shape), mode="bilinear", padding_mode="zeros", align_corners=False
        )
        s = s.view(B, C, V, V, K).permute(0, 1, 4, 2, 3).reshape(B, C * K, V, V)
        mask = (g[..., 0].abs() <= 1).float().view(1, V, V, K).permute(0, 3, 1, 2).expand(B, K, V, V)
        return self.bev_head(torch.cat([s, mask], 1).contiguous(memory_format=torch.channels_last))

    def depth_from_output(self, out: torch.Tensor) -> torch.Tensor:
        """Log-depth (B, h, w) -> metres at the camera's resolution (B, H, W)."""
        c = self.config
        d = F.interpolate(out[:, None], size=(c.camera.height_px, c.camera.width_px), mode="bilinear")[:, 0]
        return d.exp().clamp(0.05, c.max_depth_m)

    @torch.no_grad()
    def predict(self, rgb: np.ndarray, obstacle_threshold: float | None = None, rows: bool = False) -> list[EgoMap]:
        """Egocentric patches of uint8 frames (B, H, W, 3) (or one frame (H, W, 3)); a patch design's
        obstacle cells are those whose probability exceeds ``obstacle_threshold`` (None: the model's own
        ``self.obstacle_threshold``; explored: 0.5). ``rows``: through ``forward_rows``."""
        if obstacle_threshold is None:
            obstacle_threshold = self.obstacle_threshold
        single = rgb.ndim == 3
        x = torch.from_numpy(np.ascontiguousarray(rgb[None] if single else rgb))
        out = (self.forward_rows if rows else self)(self.preprocess(x))
        c = self.config
        if c.design in PATCH_DESIGNS:
            p = torch.sigmoid(out).numpy()
            maps = [EgoMap((q[0] > obstacle_threshold).astype(np.float32), (q[1] > 0.5).astype(np.float32)) for q in p]
        else:
            depth = self.depth_from_output(out).numpy()
            pitch = math.radians(c.camera.pitch_deg)
            maps = [project_depth(d, c.camera.hfov_deg, c.camera.height_m, c.projection, pitch) for d in depth]
        return maps[0] if single else maps


def bev_sampling_grid(c: LearnedMapperConfig) -> torch.Tensor:
    """(V, V * K, 2) grid_sample coordinates (x, y in [-1, 1], align_corners False) of the image pixel where
    each patch cell's point at each of ``BEV_HEIGHTS_M`` lies (cell (row, col) at offsets k = 0..K-1 of
    its row); points behind the camera or outside the image get -2 (outside: zeros)."""
    cam, pr = c.camera, c.projection
    V, res = pr.vision_range_cells, pr.resolution_m
    rows, cols = np.mgrid[0:V, 0:V]
    fwd = (V - 1 - rows + 0.5) * res
    right = (cols - V // 2 + 0.5) * res
    f_px = (cam.width_px / 2.0) / math.tan(math.radians(cam.hfov_deg) / 2.0)
    p = math.radians(cam.pitch_deg)
    out = np.empty((V, V, len(BEV_HEIGHTS_M), 2), np.float32)
    for k, h in enumerate(BEV_HEIGHTS_M):
        up = h - cam.height_m
        z = fwd * math.cos(p) + up * math.sin(p)  # along the optical axis (pitch > 0 looks up)
        ydown = fwd * math.sin(p) - up * math.cos(p)
        with np.errstate(divide="ignore", invalid="ignore"):
            x = 2 * (f_px * right / z + cam.width_px / 2.0) / cam.width_px - 1
            y = 2 * (f_px * ydown / z + cam.height_px / 2.0) / cam.height_px - 1
        bad = ~((z > 0.05) & (np.abs(x) <= 1) & (np.abs(y) <= 1))
        out[:, :, k, 0] = np.where(bad, -2.0, x)
        out[:, :, k, 1] = np.where(bad, -2.0, y)
    return torch.from_numpy(out.reshape(V, V * len(BEV_HEIGHTS_M), 2))


def patch_loss(
    logits: torch.Tensor, target: torch.Tensor, loss: str = "bce", obstacle_weight: float = 1.0, per_channel=False
):
    """Mean per-cell loss of patch logits (B, 2, V, V) against {0, 1} targets: binary cross-entropy, or focal
    (gamma 2: (1 - p_t)^2 times it); the obstacle channel's positive cells count ``obstacle_weight`` times.
    ``per_channel``: the (2,) means of the obstacle and explored channels instead of their mean."""
    if loss not in LOSSES:
        raise ValueError(f"unknown patch loss '{loss}'; choose one of {', '.join(LOSSES)}")
    t = target.float()
    ce = F.binary_cross_entropy_with_logits(logits, t, reduction="none")
    if loss == "focal":
        p = torch.sigmoid(logits)
        pt = p * t + (1 - p) * (1 - t)
        ce = ce * (1 - pt) ** 2
    if obstacle_weight != 1.0:
        w = torch.ones_like(t)
        w[:, 0] = 1.0 + (obstacle_weight - 1.0) * t[:, 0]
        ce = ce * w
    return ce.mean((0, 2, 3)) if per_channel else ce.mean()


def mapper_loss(
    model: LearnedMapper,
    out: torch.Tensor,
    batch: dict,
    loss: str = "bce",
    obstacle_weight: float = 1.0,
    aux_weight: float = 0.0,
) -> tuple[torch.Tensor, dict]:
    """The patch loss (ans, bev; ``patch_loss``) or L1 on log-depth (depth); the batch holds ``ego`` (B, 2, V,
    V) {0, 1} and ``depth`` (B, H, W) metres. With ``aux_weight`` a > 0 the batch's ``ego_aux`` (a second
    label) joins the obstacle channel: its loss is (first + a * second) / (1 + a), the explored channel's
    the first label's, and the value the mean of the two channels (``patch_loss`` when a = 0)."""
    if model.config.design in PATCH_DESIGNS:
        if aux_weight > 0:
            first = patch_loss(out, batch["ego"], loss, obstacle_weight, per_channel=True)
            second = patch_loss(out, batch["ego_aux"], loss, obstacle_weight, per_channel=True)
            obstacle = (first[0] + aux_weight * second[0]) / (1.0 + aux_weight)
            value = (obstacle + first[1]) / 2
            return value, {loss: float(value.detach()), "aux_obstacle": float(second[0].detach())}
        value = patch_loss(out, batch["ego"], loss, obstacle_weight)
        return value, {loss: float(value.detach())}
    depth = batch["depth"].float()
    pred = F.interpolate(out[:, None], size=depth.shape[-2:], mode="bilinear")[:, 0]
    mask = depth > 0
    value = (pred - depth.clamp_min(1e-3).log()).abs()[mask].mean() if mask.any() else out.sum() * 0.0
    return value, {"l1_log_depth": float(value.detach())}
