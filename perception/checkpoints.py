"""Checkpoints: ours (safetensors + a JSON config beside them), and released CroCo and DEBiT files.

Ours: ``NAME.safetensors`` holds the tensors of a ``Binocular``; ``NAME.json`` beside it holds
``{"config": DebitConfig fields, ...}`` (and whatever the trainer records). Nothing is unpickled.

Foreign ``.pth`` files are read with ``torch.load(..., weights_only=True)`` only (argparse namespaces, which
CroCo's training outputs hold, are allowed; anything else that needs unpickling is refused):

- CroCo (a dict with ``model``): constructor arguments from ``croco_kwargs`` (CroCo v2 releases), else
  from the ``args.model`` constructor string (CroCo's training outputs, e.g.
  ``"CroCoNet(enc_embed_dim=1024, enc_num_heads=16, enc_depth=24)"``, parsed as Python literals, never
  evaluated), else CroCo's defaults (v1 release: ViT-B encoder 768/12/12, decoder 512/8/16, cosine).
- DEBiT (a habitat-baselines agent checkpoint: ``state_dict`` with the binocular encoder under
  ``actor_critic.net.binocular_encoder.``, or the extracted ``{"model": ...}`` of those weights): sizes
  from the tensor shapes, head counts from the variant with those sizes. It has no RPEV head.

Loading is all or nothing: every tensor of the file must be a parameter of the model with the same shape
(cosine position tables are skipped: they are rebuilt for the model's grid; CroCo's mask token and
reconstruction head are left out when the model is built without them), and every parameter of the
model must be in the file, except the parts the format does not have (the RPEV head in foreign files, g
in CroCo files, adapters). Otherwise ``CheckpointError`` names the file and the first mismatch, before
anything is copied.
"""

from __future__ import annotations

import ast
import json
from dataclasses import asdict, fields, replace
from pathlib import Path

import torch

from .config import VARIANTS, DebitConfig
from .model import Binocular

DEBIT_PREFIX = "actor_critic.net.binocular_encoder."
CROCO_DEFAULTS = dict(
    img_size=224,
    patch_size=16,
    enc_embed_dim=768,
    enc_depth=12,
    enc_num_heads=12,
    dec_embed_dim=512,
    dec_depth=8,
    dec_num_heads=16,
    mlp_ratio=4.0,
    pos_embed="cosine",
    norm_im2_in_dec=True,
)
"""CroCoNet's constructor defaults (the v1 release was made with them)."""
CROCO_IGNORED = ("mask_ratio",)
"""Constructor arguments that do not change the weights."""
SKIPPED = ("enc_pos_embed", "dec_pos_embed")
DROPPABLE = ("mask_token", "prediction_head.")
"""CroCo's pre-training parts: left out when the model is built without them (e.g. for RPEV training)."""


class CheckpointError(ValueError):
    """A checkpoint that cannot be loaded (one line: the file and the first problem)."""


SHIPPED = Path(__file__).resolve().parent / "weights" / "debit-n.safetensors"
"""The encoder this project trained and ships (its model card is ``weights/MODEL_CARD.md``): the default of
``--perception debit`` and of ``eval rpev``."""


def shipped() -> Path:
    """The shipped encoder's file; ``CheckpointError`` when the installation lacks it."""
    if not SHIPPED.is_file() or not SHIPPED.with_suffix(".json").is_file():
        raise CheckpointError(
            f"the shipped encoder '{SHIPPED}' (or its .json) is missing from this installation; reinstall "
            "ans-debit or give a checkpoint (--checkpoint FILE)"
        )
    return SHIPPED


def resolve(path: str | Path | None) -> Path:
    """The file a checkpoint argument names: None -> the shipped encoder; a training run directory -> its
    ``model.safetensors``; anything else as given."""
    if path is None or str(path) == "":
        return shipped()
    p = Path(path)
    if p.is_dir():
        if (p / "model.safetensors").is_file():
            return p / "model.safetensors"
        raise CheckpointError(
            f"checkpoint '{p}' is a directory without model.safetensors (a finished 'ans-debit train' run has one)"
        )
    return p


# --------------------------------------------------------------------------------------- ours
def save(model: Binocular, path: str | Path, meta: dict | None = None, dtype: torch.dtype | None = None) -> Path:
    """Write ``path`` (.safetensors) and its JSON config beside it; returns the JSON path. ``dtype`` (e.g.
    ``torch.float16``, to halve a shipped file) stores the floating-point tensors in that type; loading casts
    them back to the model's."""
    from safetensors.torch import save_file

    path = Path(path)
    tensors = {k: v.detach().contiguous() for k, v in model.state_dict().items() if k not in SKIPPED}
    if dtype is not None:
        tensors = {k: v.to(dtype) if v.is_floating_point() else v for k, v in tensors.items()}
    tmp = path.with_name(path.name + ".tmp")
    save_file(tensors, str(tmp))
    tmp.replace(path)
    side = path.with_suffix(".json")
    doc = {"config": asdict(model.config), **(meta or {})}
    tmpj = side.with_name(side.name + ".tmp")
    tmpj.write_text(json.dumps(doc, indent=2) + "\n")
    tmpj.replace(side)
    return side


def _config_from_dict(d: dict, where: str) -> DebitConfig:
    known = {f.name for f in fields(DebitConfig)}
    unknown = sorted(set(d) - known)
    if unknown:
        raise CheckpointError(f"{where}: unknown config field '{unknown[0]}'")
    try:
        return DebitConfig(**d).check()
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"{where}: bad config ({e})") from None


def _read_ours(path: Path) -> tuple[DebitConfig, dict]:
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    side = path.with_suffix(".json")
    if not side.is_file():
        raise CheckpointError(f"checkpoint '{path}': its config '{side.name}' is missing beside it")
    try:
        doc = json.loads(side.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise CheckpointError(f"checkpoint config '{side}' is not readable JSON ({e})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("config"), dict):
        raise CheckpointError(f"checkpoint config '{side}' has no 'config' object")
    cfg = _config_from_dict(doc["config"], str(side))
    try:
        state = load_file(str(path))
    except (SafetensorError, OSError, RuntimeError, ValueError) as e:
        raise CheckpointError(f"checkpoint '{path}' is not a readable safetensors file ({e}); truncated?") from None
    return cfg, state


# ------------------------------------------------------------------------------------- foreign
def parse_constructor(text: str) -> dict:
    """``"CroCoNet(a=1, pos_embed='RoPE100')"`` -> ``{"a": 1, "pos_embed": "RoPE100"}``: keyword arguments
    that are Python literals only (nothing is evaluated)."""
    try:
        node = ast.parse(text.strip(), mode="eval").body
    except SyntaxError:
        raise CheckpointError(f"constructor string {text!r} is not a call") from None
    if not isinstance(node, ast.Call) or node.args:
        raise CheckpointError(f"constructor string {text!r} must be NAME(keyword=literal, ...)")
    out = {}
    for kw in node.keywords:
        if kw.arg is None:
            raise CheckpointError(f"constructor string {text!r} uses **kwargs")
        try:
            out[kw.arg] = ast.literal_eval(kw.value)
        except ValueError:
            raise CheckpointError(f"constructor argument {kw.arg} in {text!r} is not a literal") from None
    return out


def _torch_load(path: Path):
    import argparse
    import pickle

    try:
        with torch.serialization.safe_globals([argparse.Namespace]):
            return torch.load(str(path), map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        import re

        m = re.search(r"Unsupported global: (GLOBAL \S+)", str(e))
        if m is None:
            raise CheckpointError(
                f"checkpoint '{path}' is not a readable torch file; truncated or not a checkpoint?"
            ) from None
        raise CheckpointError(
            f"checkpoint '{path}' needs unpickling objects other than tensors ({m.group(1)}); only weights are read"
        ) from None
    except (RuntimeError, EOFError, OSError, ValueError, AttributeError) as e:
        raise CheckpointError(
            f"checkpoint '{path}' is not a readable torch file ({type(e).__name__}: {e}); truncated?"
        ) from None


def _croco_config(ckpt: dict, path: Path, img_size: int) -> DebitConfig:
    if "croco_kwargs" in ckpt:
        kwargs = dict(ckpt["croco_kwargs"])
    elif "args" in ckpt and getattr(ckpt["args"], "model", None):
        s = str(ckpt["args"].model)
        if not s.startswith("CroCoNet("):
            raise CheckpointError(f"checkpoint '{path}': args.model {s!r} is not a CroCoNet constructor")
        kwargs = parse_constructor(s)
    else:
        kwargs = {}
    unknown = sorted(set(kwargs) - set(CROCO_DEFAULTS) - set(CROCO_IGNORED))
    if unknown:
        raise CheckpointError(f"checkpoint '{path}': unsupported CroCo argument '{unknown[0]}'")
    k = {**CROCO_DEFAULTS, **{a: b for a, b in kwargs.items() if a not in CROCO_IGNORED}}
    k["img_size"] = img_size  # cosine tables are rebuilt for our grid; RoPE needs none
    return _config_from_dict({**k, "variant": "croco", "croco_head": True}, str(path))


def _infer_debit_config(state: dict, path: Path) -> DebitConfig:
    def shape(key):
        if key not in state:
            raise CheckpointError(f"checkpoint '{path}': missing key '{key}' for a DEBiT binocular encoder")
        return tuple(state[key].shape)

    enc = shape("patch_embed.proj.weight")[0]
    dec = shape("decoder_embed.weight")[0]
    proj = shape("head.proj.weight")[0]
    enc_depth = len({k.split(".")[1] for k in state if k.startswith("enc_blocks.")})
    dec_depth = len({k.split(".")[1] for k in state if k.startswith("dec_blocks.")})
    for cfg in VARIANTS.values():
        if (cfg.enc_embed_dim, cfg.enc_depth, cfg.dec_embed_dim, cfg.dec_depth) == (enc, enc_depth, dec, dec_depth):
            return replace(cfg, proj_dim=proj).check()
    raise CheckpointError(
        f"checkpoint '{path}': encoder {enc_depth} x {enc}, decoder {dec_depth} x {dec} match no known variant "
        f"({', '.join(VARIANTS)})"
    )


def read(path: str | Path, img_size: int = 112) -> tuple[DebitConfig, dict, str]:
    """(config, tensors, format) of a checkpoint: format is ours, croco or debit. ``path`` as ``resolve``
    takes it."""
    path = resolve(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint '{path}' does not exist")
    if path.suffix == ".safetensors":
        cfg, state = _read_ours(path)
        return cfg, state, "ours"
    ckpt = _torch_load(path)
    if not isinstance(ckpt, dict):
        raise CheckpointError(f"checkpoint '{path}' holds a {type(ckpt).__name__}, not a dict of weights")
    if isinstance(ckpt.get("state_dict"), dict):
        state = {k[len(DEBIT_PREFIX) :]: v for k, v in ckpt["state_dict"].items() if k.startswith(DEBIT_PREFIX)}
        if not state:
            raise CheckpointError(f"checkpoint '{path}' has a state_dict without '{DEBIT_PREFIX}*' weights")
        return replace(_infer_debit_config(state, path), img_size=img_size), state, "debit"
    if isinstance(ckpt.get("model"), dict):
        state = ckpt["model"]
        if "head.proj.weight" in state:  # DEBiT's extracted binocular weights
            return replace(_infer_debit_config(state, path), img_size=img_size), state, "debit"
        return _croco_config(ckpt, path, img_size), state, "croco"
    raise CheckpointError(f"checkpoint '{path}' has neither 'model' (CroCo) nor 'state_dict' (habitat-baselines)")


OPTIONAL = {
    "ours": (".adapter.",),
    "croco": ("rpev_head.", "head.", ".adapter."),
    "debit": ("rpev_head.", ".adapter.", "mask_token", "prediction_head."),
}


def check_state(model: Binocular, state: dict, fmt: str, path, fresh: tuple[str, ...] = ()) -> dict:
    """The tensors to load, after checking every key and shape (module docstring); keys starting with a
    prefix in ``fresh`` are neither loaded nor required (those parts keep the model's own initialisation)."""
    own = model.state_dict()
    load = {}
    for k, v in state.items():
        if k in SKIPPED or (k.startswith(DROPPABLE) and k not in own) or (fresh and k.startswith(fresh)):
            continue
        if not isinstance(v, torch.Tensor):
            raise CheckpointError(f"checkpoint '{path}': '{k}' is a {type(v).__name__}, not a tensor")
        if k not in own:
            raise CheckpointError(f"checkpoint '{path}': unexpected key '{k}' (not a parameter of this model)")
        if tuple(v.shape) != tuple(own[k].shape):
            raise CheckpointError(
                f"checkpoint '{path}': '{k}' has shape {tuple(v.shape)}, the model expects {tuple(own[k].shape)}"
            )
        load[k] = v
    for k in own:
        if (
            k not in load
            and k not in SKIPPED
            and not (fresh and k.startswith(fresh))
            and not any(p in k if p.startswith(".") else k.startswith(p) for p in OPTIONAL[fmt])
        ):
            raise CheckpointError(f"checkpoint '{path}': missing key '{k}'")
    return load


def load(path: str | Path, config: DebitConfig | None = None, fresh: tuple[str, ...] = (), **overrides) -> Binocular:
    """A ``Binocular`` with the weights of ``path``. ``config`` (or field ``overrides``, e.g. adapter_dim)
    changes the model built for the file; its sizes must still match the file's. ``fresh`` (key prefixes,
    e.g. ``("rpev_head.",)``) leaves those parts as initialised."""
    cfg, state, fmt = read(path, img_size=(config.img_size if config else overrides.get("img_size", 112)))
    if config is not None:
        for f in ("enc_embed_dim", "enc_depth", "dec_embed_dim", "dec_depth", "patch_size", "pos_embed"):
            if getattr(config, f) != getattr(cfg, f):
                raise CheckpointError(
                    f"checkpoint '{path}' is a {cfg.variant} model ({f} {getattr(cfg, f)}), not the requested "
                    f"{config.variant} ({f} {getattr(config, f)})"
                )
        cfg = replace(config, croco_head=config.croco_head or (fmt == "croco"))
    cfg = replace(cfg, **overrides).check()
    model = Binocular(cfg)
    model.load_state_dict(check_state(model, state, fmt, path, fresh), strict=False)
    model.checkpoint_format = fmt
    return model
