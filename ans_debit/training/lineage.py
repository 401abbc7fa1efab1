"""Where a checkpoint came from: the stages of a training run and of the runs it started from (``lineage``),
the record of the checkpoint a run starts from as it was then (``init_record``), the seconds a run trained
(``seconds_from_log`` for states that did not record them), and ``export``: a finished encoder run turned into
a shipped checkpoint whose card holds every stage's command, seed, steps, pairs, time and held-out figures
(``ans-debit train export``; the mapper's and the pose estimator's export build on these records). Also the
config record's rules: which settings were added after older runs began (``LEGACY``: a resume of such a run
accepts their absence, ``resume_difference``) and the command-line flag of each setting (``FLAGS``: a
stage's command on the card is rebuilt from its config)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

from ..base.errors import UserError
from ..base.rundir import file_sha


def seconds_from_log(path: Path) -> float:
    """Training seconds of a run as its log.csv has them (every 10 steps: pairs / pairs_per_s); for runs
    whose state does not record them."""
    total = 0.0
    if not path.exists():
        return total
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    prev = 0
    for r in rows:
        step, rate = int(r["step"]), float(r["pairs_per_s"])
        if rate > 0 and step > prev:
            total += (step - prev) * batch_of(path.parent) / rate
        prev = step
    return total


def batch_of(run: Path) -> int:
    return int(json.loads((run / "config.json").read_text())["train"]["batch_size"])


def _sidecar(init) -> dict:
    """The JSON beside an ``ans-debit train`` checkpoint (its train config and model config); {} for other
    files (CroCo / DEBiT releases have no RPEV head to keep)."""
    from perception.checkpoints import CheckpointError, resolve

    try:
        doc = json.loads(resolve(init).with_suffix(".json").read_text())
        return doc if isinstance(doc, dict) else {}
    except (CheckpointError, OSError, ValueError):
        return {}


def _stage(run: Path, command_of=None) -> dict:
    """The card data of one finished training run."""
    doc = json.loads((run / "config.json").read_text())
    card = json.loads((run / "model.json").read_text())
    t = doc["train"]
    seconds, source = card.get("train_seconds"), "trainer"
    if seconds is None:
        seconds, source = round(seconds_from_log(run / "log.csv"), 2), "log.csv (pairs / pairs_per_s)"
    cmds = (run / "commands.txt").read_text().splitlines() if (run / "commands.txt").exists() else []
    stage = {
        "run": str(run),
        "task": t["task"],
        "variant": card["config"]["variant"],
        "command": command_of(doc, str(run)) if command_of else None,
        "commands_run": cmds,
        "seed": t["seed"],
        "init": t["init"],
        "steps": card["steps"],
        "batch_size": t["batch_size"],
        "pairs_seen": card.get("pairs_seen", card["steps"] * t["batch_size"]),
        "group_views": doc.get("data", {}).get("group_views", 0),
        "train_seconds": seconds,
        "train_seconds_from": source,
        "processes": card.get("processes", 1),
        "hardware": card.get("hardware"),
        "final_eval": card.get("final_eval"),
    }
    if t["init"]:
        rec = _init_json(run)
        if rec is not None:
            stage["init_sha256"] = rec.get("sha256")
        else:  # a run from before init.json: the file's hash now
            init = _init_path(t["init"])
            stage["init_sha256"] = file_sha(init) if init.is_file() else None
    return stage


def _init_path(init: str) -> Path:
    """The file a run's ``--init`` names (as given where it does not resolve)."""
    from perception.checkpoints import CheckpointError, resolve

    try:
        return resolve(init)
    except CheckpointError:
        return Path(init)


def _is_run_model(path: Path) -> bool:
    """Whether ``path`` is a training run's own model (its run directory beside it), not a shipped file."""
    return (path.parent / "config.json").is_file() and (path.parent / "model.json").is_file()


def _init_json(run: Path) -> dict | None:
    try:
        doc = json.loads((Path(run) / "init.json").read_text())
    except (OSError, ValueError):
        return None
    return doc if isinstance(doc, dict) else None


def init_record(init: str) -> dict:
    """The checkpoint a run starts from (``--init``), recorded when it starts: its path, sha256 and the
    stages on its card (None for a file without a card: a training run's own model, a foreign release)."""
    path = _init_path(init)
    rec = {"init": init, "path": str(path), "sha256": file_sha(path) if path.is_file() else None, "card_stages": None}
    if path.is_file() and not _is_run_model(path):
        stages = (_sidecar(path).get("card") or {}).get("stages")
        if isinstance(stages, list):
            rec["card_stages"] = [e for e in stages if isinstance(e, dict)]
    return rec


def lineage(run: Path, command_of=None) -> list[dict]:
    """The stages that made a run's model, first first: the run, and the runs its ``--init`` came from."""
    from perception.checkpoints import CheckpointError, resolve

    stages, seen = [], set()
    while True:
        run = run.resolve()
        if run in seen:
            raise UserError(f"training run '{run}' starts from itself")
        seen.add(run)
        for f in ("config.json", "model.json", "model.safetensors"):
            if not (run / f).is_file():
                raise UserError(
                    f"'{run}' is not a finished training run (no {f}); finish it with 'ans-debit train ... --resume'"
                )
        stage = _stage(run, command_of)
        stages.insert(0, stage)
        if not stage["init"]:
            return stages
        try:
            init = resolve(stage["init"])
        except CheckpointError:
            return stages
        if not _is_run_model(init):
            # a shipped checkpoint carries its own stages on its card (a session that continues from the last
            # committed checkpoint: its run directory is gone); a foreign one is recorded by its hash only.
            # The card is the one recorded when the run started (init.json); a run from before that record
            # reads the file now, and refuses it when it is this run's own export.
            rec = _init_json(run)
            if rec is not None:
                earlier = rec.get("card_stages")
            else:
                earlier = (_sidecar(init).get("card") or {}).get("stages") if init.is_file() else None
                if isinstance(earlier, list) and any(
                    isinstance(e, dict) and e.get("run") == stage["run"] for e in earlier
                ):
                    raise UserError(
                        f"'{init}', which run '{run}' started from, is now that run's own export (its card lists "
                        "the run): restore the checkpoint it started from (for example with git checkout) and "
                        "export again"
                    )
            if isinstance(earlier, list):
                stages[0]["init_card"] = str(init)
                stages[:0] = [{**e, "from_card_of": str(init)} for e in earlier if isinstance(e, dict)]
            return stages
        run = init.parent


def export(run: Path, out: Path, half: bool = False, command_of=None) -> dict:
    """Write a finished run's model to ``out`` (.safetensors + .json) with its card data: every stage that
    made it (``lineage``; ``command_of(config_doc, run_dir)`` gives each stage's command), the dtype, and
    how far the stored weights are from the trained ones."""
    import torch

    from perception.checkpoints import CheckpointError, load, save
    from perception.model import Binocular

    from ..base.rundir import atomic_write_text, dumps

    run, out = Path(run), Path(out)
    if out.suffix != ".safetensors":
        raise UserError(f"--out '{out}' must end in .safetensors (its .json is written beside it)")
    if out.exists() or out.with_suffix(".json").exists():
        raise UserError(f"'{out}' already exists; choose another --out or remove it first")
    stages = lineage(run, command_of)
    try:
        model = load(run / "model.safetensors").eval()
    except CheckpointError as e:
        raise UserError(str(e)) from None
    out.parent.mkdir(parents=True, exist_ok=True)
    dtype = torch.float16 if half else None
    meta = {
        "card": {
            "exported_from": str(run.resolve()),
            "dtype": "float16" if half else "float32",
            "stages": stages,
            "total_train_seconds": round(sum(s["train_seconds"] for s in stages), 2),
            "total_pairs_seen": sum(s["pairs_seen"] for s in stages),
        }
    }
    save(model, out, meta, dtype=dtype)
    back = load(out).eval()
    g = torch.Generator().manual_seed(0)
    obs, goal = (torch.rand(8, 3, model.config.img_size, model.config.img_size, generator=g) for _ in range(2))
    with torch.no_grad():
        obs, goal = Binocular.preprocess(obs), Binocular.preprocess(goal)
        a, b = model.rpev(obs, goal), back.rpev(obs, goal)
    diff = {k: float((getattr(a, k) - getattr(b, k)).abs().max()) for k in ("t", "R", "v")}
    meta["card"]["stored_vs_trained_max_abs_diff"] = diff
    side = out.with_suffix(".json")
    doc = json.loads(side.read_text())
    doc.update(meta)
    atomic_write_text(side, dumps(doc, indent=2) + "\n")
    return {
        "out": str(out),
        "bytes": out.stat().st_size,
        "dtype": meta["card"]["dtype"],
        "max_abs_diff": diff,
        "stages": [{k: s[k] for k in ("task", "steps", "pairs_seen", "train_seconds")} for s in stages],
    }


def resume_difference(old: dict, now: dict) -> tuple[str, object, object] | None:
    """The first difference between a run's config.json (``old``) and the settings of its resume (``now``),
    both JSON forms, or None. A setting added since the run began (``LEGACY``) and absent from
    ``old`` is no difference when ``now`` has its old default: the run went that way."""
    from ..base.configtools import first_difference

    return first_difference(old, without_legacy(old, now))


def without_legacy(old: dict, now: dict) -> dict:
    """``now`` (a JSON form) less each ``LEGACY`` setting (dotted path, at any depth) that ``old`` lacks and
    ``now`` has at the value the older runs went with."""
    now = json.loads(json.dumps(now))
    for key, value in LEGACY.items():
        *path, name = key.split(".")
        have, mine = old, now
        for part in path:
            have = have.get(part, {}) if isinstance(have, dict) else {}
            mine = mine.get(part, {}) if isinstance(mine, dict) else {}
        if isinstance(mine, dict) and name not in have and name in mine and mine[name] == value:
            del mine[name]
    return now


FLAGS = (
    ("variant", "train.variant"),
    ("init", "train.init"),
    ("steps", "train.steps"),
    ("batch-size", "train.batch_size"),
    ("lr", "train.lr"),
    ("min-lr", "train.min_lr"),
    ("head-lr-scale", "train.head_lr_scale"),
    ("warmup-steps", "train.warmup_steps"),
    ("weight-decay", "train.weight_decay"),
    ("grad-clip", "train.grad_clip"),
    ("mask-ratio", "train.mask_ratio"),
    ("tau", "train.tau"),
    ("rpev-head", "train.rpev_head"),
    ("covis-weight", "train.covis_weight"),
    ("corr-weight", "train.corr_weight"),
    ("balance-range", "train.balance_range"),
    ("balance-v", "data.balance_v"),
    ("group-views", "data.group_views"),
    ("patch-embed", "train.patch_embed"),
    ("snapshot-every", "train.snapshot_every"),
    ("seed", "train.seed"),
    ("eval-every", "train.eval_every"),
    ("ckpt-every", "train.ckpt_every"),
    ("scenes-per-chunk", "data.scenes_per_chunk"),
    ("steps-per-chunk", "data.steps_per_chunk"),
    ("mix-chunks", "data.mix_chunks"),
    ("goals", "data.pool.goals"),
    ("goal-camera", "data.pool.goal_camera"),
    ("workers", "data.workers"),
    ("val-scenes", "data.val_scenes"),
    ("val-pairs", "data.val_pairs"),
    ("v2-share", "data.v2_share"),
    ("v3-share", "data.v3_share"),
    ("v4-share", "data.v4_share"),
    ("device", "train.device"),
    ("threads", "train.threads"),
)
"""``train croco|rpev`` flags and the config.json keys they set."""

LEGACY = {
    "data.mix_chunks": 1,
    "train.head_lr_scale": 1.0,
    "train.rpev_head": "flat",
    "train.covis_weight": 0.0,
    "train.corr_weight": 0.0,
    "train.balance_range": 0.0,
    "data.balance_v": 0.0,
    "data.group_views": 0,
    "train.patch_embed": "linear",
    "train.snapshot_every": 0,
    "data.label": "depth",
    "train.loss": "bce",
    "train.obstacle_weight": 1.0,
    "train.bev_channels": 16,
    "data.patches": "depth",
    "data.mapper_checkpoint": "",
    "data.pool.goal_camera": "agent",
    "train.aux_weight": 0.0,
    "train.init": "",
    "data.aux_label": "",
    "data.v2_share": 0.0,
    "data.v3_share": 0.0,
    "data.v4_share": 0.0,
    "data.scenes": "",
    "data.scenes_up": "y",
    "data.scenes_scale": 1.0,
    "data.height_jitter_m": 0.0,
    "data.pitch_jitter_deg": 0.0,
    "data.image_noise": 0.0,
    "data.pool.height_jitter_m": 0.0,
    "data.pool.pitch_jitter_deg": 0.0,
}
"""Settings added after runs were made with them absent, and the value those runs went with."""


def get_key(doc: dict, key: str):
    for part in key.split("."):
        doc = doc[part]
    return doc
