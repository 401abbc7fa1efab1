"""``perception describe | features | predict``: the DEBiT encoder on an image pair."""

from __future__ import annotations

import json

from ..base.errors import UserError
from .common import _check_out, _number


def cmd_perception_describe(args) -> int:
    import time as _time
    from dataclasses import asdict

    import torch

    from perception.config import variant
    from perception.model import Binocular

    try:
        cfg = variant(args.variant)
    except ValueError as e:
        raise UserError(str(e)) from None
    model = Binocular(cfg).eval()
    groups = model.parameter_groups()
    res = {
        "variant": cfg.variant,
        "config": asdict(cfg),
        "params_binocular": groups["binocular"],
        "params_rpev_head": groups["rpev_head"],
        "params_total": sum(groups.values()),
    }
    if args.time:
        torch.set_num_threads(args.threads)
        x = torch.rand(1, 3, cfg.img_size, cfg.img_size)
        with torch.no_grad():
            goal = model.encode(x)
            for _ in range(3):
                model.rpev(x, goal)
            n, t0 = 0, _time.perf_counter()
            while _time.perf_counter() - t0 < args.seconds:
                model.rpev(x, goal)
                n += 1
            res["ms_per_step_cached_goal"] = round((_time.perf_counter() - t0) / n * 1000, 2)
            n, t0 = 0, _time.perf_counter()
            while _time.perf_counter() - t0 < args.seconds:
                model.rpev(x, x)
                n += 1
            res["ms_per_step_uncached"] = round((_time.perf_counter() - t0) / n * 1000, 2)
            res["threads"] = args.threads
    print(json.dumps(res) if args.json else json.dumps(res, indent=2))
    return 0


def _read_image(path: str):
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise UserError(f"cannot read the image '{path}'; give a PNG or JPEG file")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def _model_for(args):
    from perception.checkpoints import CheckpointError
    from perception.inference import load_model

    try:
        return load_model(args.checkpoint)
    except CheckpointError as e:
        raise UserError(str(e)) from None


def cmd_perception_features(args) -> int:
    import numpy as np

    from perception.inference import features

    out = _check_out(args.out)
    model = _model_for(args)
    f = features(model, _read_image(args.obs), _read_image(args.goal))
    tmp = out.with_name(out.name + ".tmp.npz")
    try:
        np.savez(tmp, **f)
        tmp.replace(out)
    except OSError as e:
        tmp.unlink(missing_ok=True)
        raise UserError(f"cannot write '{out}': {e.strerror}") from None
    print(json.dumps({k: list(v.shape) for k, v in f.items()} | {"out": str(out)}))
    return 0


def cmd_perception_predict(args) -> int:
    from perception.inference import predict

    r = predict(_model_for(args), _read_image(args.obs), _read_image(args.goal))
    print(
        json.dumps(
            {
                "t": [round(float(x), 6) for x in r.t],
                "R": [[round(float(x), 6) for x in row] for row in r.R],
                "v": round(r.v, 6),
            }
        )
    )
    return 0


def _add_perception(sub) -> None:
    pe = sub.add_parser("perception", help="the DEBiT encoder").add_subparsers(dest="perception_command", required=True)
    de = pe.add_parser("describe", help="a variant's configuration and parameter counts")
    de.add_argument("--variant", default="debit-t")
    de.add_argument("--time", action="store_true", help="also measure ms per step (batch 1)")
    de.add_argument("--seconds", type=_number(float, 0, 600, lo_open=True), default=2.0)
    de.add_argument("--threads", type=_number(int, 1, 256), default=2)
    de.add_argument("--json", action="store_true")
    de.set_defaults(func=cmd_perception_describe)
    for name, func, what in (
        ("features", cmd_perception_features, "encoder and decoder tokens of an image pair"),
        ("predict", cmd_perception_predict, "(t, R, v) of an image pair"),
    ):
        q = pe.add_parser(name, help=what)
        q.add_argument("--checkpoint", required=True)
        q.add_argument("--obs", required=True, help="the observation image (PNG or JPEG)")
        q.add_argument("--goal", required=True, help="the goal image")
        if name == "features":
            q.add_argument("--out", required=True, help=".npz file with enc_obs, enc_goal and dec")
        q.set_defaults(func=func)
