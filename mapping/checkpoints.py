"""Checkpoints of the mapping models (the learned mapper, the pose estimator): ``NAME.safetensors`` with the
tensors and ``NAME.json`` beside it: ``{"kind": ..., "config": {...}, ...card data}``. Nothing is unpickled.

Loading is all or nothing: the JSON must name the expected kind of model and a valid config of it, and the
file must hold exactly the model's tensors with the model's shapes; otherwise ``CheckpointError`` (from
``perception.checkpoints``: one line naming the file and the first mismatch) is raised before anything is
copied. A training run's directory stands for its ``model.safetensors``.
"""

from __future__ import annotations

import json
from dataclasses import asdict, fields, is_dataclass
from pathlib import Path

from perception.checkpoints import CheckpointError

WEIGHTS = Path(__file__).resolve().parent / "weights"
"""Where ans-debit's own mapping models are shipped (``weights/MODEL_CARD.md``)."""


def _dataclass_from(cls, d, where: str):
    if not isinstance(d, dict):
        raise CheckpointError(f"{where}: config must be an object, not {type(d).__name__}")
    known = {f.name: f for f in fields(cls)}
    unknown = sorted(set(d) - set(known))
    if unknown:
        raise CheckpointError(f"{where}: unknown config field '{unknown[0]}' (not a {cls.__name__})")
    kw = {}
    for name, value in d.items():
        default = getattr(cls(), name)
        kw[name] = _dataclass_from(type(default), value, where) if is_dataclass(default) else value
    try:
        cfg = cls(**kw)
        return cfg.check() if hasattr(cfg, "check") else cfg
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"{where}: bad config ({e})") from None


def resolve(path: str | Path | None, default: Path) -> Path:
    """None -> ``default`` (the shipped file); a run directory -> its model.safetensors; else as given."""
    p = Path(default if path is None or str(path) == "" else path)
    if p.is_dir():
        if (p / "model.safetensors").is_file():
            return p / "model.safetensors"
        raise CheckpointError(
            f"checkpoint '{p}' is a directory without model.safetensors (a finished training run has one)"
        )
    if not p.is_file():
        hint = " (the shipped one is missing from this installation; reinstall ans-debit)" if path is None else ""
        raise CheckpointError(f"checkpoint '{p}' does not exist{hint}")
    return p


def save_model(model, kind: str, path: str | Path, meta: dict | None = None, half: bool = False) -> Path:
    """Write ``path`` and its JSON (atomic); ``half`` stores floating-point tensors as float16."""
    from safetensors.torch import save_file

    path = Path(path)
    tensors = {k: v.detach().contiguous() for k, v in model.state_dict().items()}
    if half:
        tensors = {k: v.half() if v.is_floating_point() else v for k, v in tensors.items()}
    tmp = path.with_name(path.name + ".tmp")
    save_file(tensors, str(tmp))
    tmp.replace(path)
    side = path.with_suffix(".json")
    tmpj = side.with_name(side.name + ".tmp")
    tmpj.write_text(json.dumps({"kind": kind, "config": asdict(model.config), **(meta or {})}, indent=2) + "\n")
    tmpj.replace(side)
    return side


def load_model(path: Path, kind: str, config_cls, build):
    """The model of kind ``kind`` in ``path``: its config read into ``config_cls``, built by ``build(config)``,
    its tensors checked against the model's before they are copied."""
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
    got = doc.get("kind") or ("debit" if "patch_size" in doc["config"] else "unknown")
    if got != kind:
        raise CheckpointError(f"checkpoint '{path}' holds a {got} model, not a {kind} model")
    model = build(_dataclass_from(config_cls, doc["config"], f"checkpoint '{path}'"))
    try:
        tensors = load_file(str(path))
    except (SafetensorError, OSError, RuntimeError, ValueError) as e:
        raise CheckpointError(f"checkpoint '{path}' is not a readable safetensors file ({e}); truncated?") from None
    want = model.state_dict()
    for k, v in tensors.items():
        if k not in want:
            raise CheckpointError(f"checkpoint '{path}': unexpected tensor '{k}' for this {kind} config")
        if tuple(v.shape) != tuple(want[k].shape):
            raise CheckpointError(
                f"checkpoint '{path}': tensor '{k}' has shape {tuple(v.shape)}, the model's is {tuple(want[k].shape)}"
            )
    missing = [k for k in want if k not in tensors]
    if missing:
        raise CheckpointError(f"checkpoint '{path}': missing tensor '{missing[0]}' for this {kind} config")
    model.load_state_dict({k: v.to(want[k].dtype) for k, v in tensors.items()})
    return model.eval()


def save_mapper(model, path: str | Path, meta: dict | None = None, half: bool = False) -> Path:
    return save_model(model, "mapper", path, meta, half)


def obstacle_level(doc: dict, where: str) -> float:
    """The obstacle decision level a mapper's JSON gives: its ``obstacle_threshold`` (written by ``train
    export``), else ``w / (1 + w)`` for a training run's JSON trained with ``obstacle_weight`` w (the level
    that undoes the weight of the positive cells in the loss), else 0.5."""
    if "obstacle_threshold" in doc:
        level = doc["obstacle_threshold"]
        if isinstance(level, bool) or not isinstance(level, (int, float)) or not 0.0 < float(level) < 1.0:
            raise CheckpointError(f"{where}: obstacle_threshold must be a number in (0, 1), not {level!r}")
        return float(level)
    train = doc.get("train")
    w = train.get("obstacle_weight", 1.0) if isinstance(train, dict) else 1.0
    if isinstance(w, bool) or not isinstance(w, (int, float)) or not float(w) > 0.0:
        raise CheckpointError(f"{where}: train.obstacle_weight must be a positive number, not {w!r}")
    return float(w) / (1.0 + float(w))


def load_mapper(path: str | Path | None = None):
    """A learned mapper (None: the shipped one), in eval mode, with ``obstacle_threshold`` set from its JSON
    (``obstacle_level``)."""
    from .learned import LearnedMapper, LearnedMapperConfig

    p = resolve(path, WEIGHTS / "mapper.safetensors")
    model = load_model(p, "mapper", LearnedMapperConfig, LearnedMapper)
    model.obstacle_threshold = obstacle_level(json.loads(p.with_suffix(".json").read_text()), f"checkpoint '{p}'")
    return model
