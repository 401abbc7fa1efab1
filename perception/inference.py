"""The documented Python API of the goal detector, for one pair of images.

    from perception import inference
    model = inference.load_model("ckpt.safetensors")          # or a CroCo / DEBiT .pth
    f = inference.features(model, obs_rgb, goal_rgb)          # enc_obs, enc_goal, dec (float32 arrays)
    t, R, v = inference.predict(model, obs_rgb, goal_rgb)     # perception.types.RPEV

Images are uint8 RGB arrays (H, W, 3); they are resized to the model's input size (area interpolation) and
normalised with the ImageNet mean and standard deviation. ``features`` returns the encoder tokens after the
encoder norm of both images (N, C_enc) and the decoder tokens after the decoder norm (N, C_dec), with the
observation's tokens as the queries: the numbers to compare with CroCo's own code.
"""

from __future__ import annotations

import numpy as np

from .types import RPEV


def load_model(path, config=None):
    from .checkpoints import load

    return load(path, config).eval()


def _tensor(model, rgb: np.ndarray):
    import cv2
    import torch

    from .model import Binocular

    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"expected a uint8 RGB image (H, W, 3), not {rgb.dtype} {rgb.shape}")
    S = model.config.img_size
    if rgb.shape[:2] != (S, S):
        rgb = cv2.resize(rgb, (S, S), interpolation=cv2.INTER_AREA)
    return Binocular.preprocess(torch.from_numpy(np.ascontiguousarray(rgb))[None])


def features(model, obs_rgb: np.ndarray, goal_rgb: np.ndarray) -> dict:
    import torch

    with torch.no_grad():
        obs, goal = model.encode(_tensor(model, obs_rgb)), model.encode(_tensor(model, goal_rgb))
        dec = model.decode(obs, goal)
    return {"enc_obs": obs.x[0].numpy(), "enc_goal": goal.x[0].numpy(), "dec": dec[0].numpy()}


def predict(model, obs_rgb: np.ndarray, goal_rgb: np.ndarray) -> RPEV:
    import torch

    with torch.no_grad():
        r = model.rpev(_tensor(model, obs_rgb), _tensor(model, goal_rgb))
    return RPEV(r.t[0].numpy().astype(float), r.R[0].numpy().astype(float), float(r.v[0]))
