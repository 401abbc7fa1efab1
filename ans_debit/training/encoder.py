"""``ans-debit train croco|rpev``: the training data rendered by the simulator, the run directory, resume,
held-out evaluation and figures around ``perception.train``.

Data. Training runs on chunks: chunk c is the view pools (``ans_debit.training.pairs``) of ``scenes_per_chunk``
training apartments drawn from (seed, c), with their pairs labelled; chunk c serves the steps
c * steps_per_chunk .. (c + 1) * steps_per_chunk - 1. Worker processes (``workers``) render the next
``prefetch`` chunks while the model trains on the current one. Batch k takes ``batch_size`` pairs of its
chunk drawn with (seed, k), and, for CroCo, masks drawn with (seed, k) too, so what a step sees does not
depend on timing, on the number of workers or on where a run was resumed.

- RPEV pairs: each view with its goal view (DEBiT's pairs: five geodesic parts of a path), labelled with
  (t, R, v*), the co-visibility of each observation patch (is it seen in the goal image: v*'s patch test
  the other way round) and its correspondence (the goal patch its centre lands in, or -1). With
  ``balance_v`` > 0 that share of each batch is drawn evenly over five bins of v* (0, (0, 0.25], ...,
  (0.75, 1]) instead of uniformly: more than half of the pairs have v* = 0, and the L1 loss drives an
  unsure prediction to the median (0), so without it no prediction reached 0.5.
- CroCo pairs: two views of the same path (goal view included) that overlap: v* of each in the other at
  least ``croco_min_overlap``.

Run directory (``--out``): ``config.json`` (the train and data configs), ``log.csv`` (per logged step:
loss and its parts, learning rate, pairs/s, the share of time spent waiting for data), ``eval.csv``
(held-out figures every ``eval_every`` steps: ``eval rpev``'s metrics on fixed val pairs for RPEV, the
masked reconstruction loss on fixed val pairs for CroCo), ``state.safetensors`` (+ ``.json``: the train
state, every ``ckpt_every`` steps), ``model.safetensors`` + ``model.json`` (the final model and its card
data: steps, pairs seen, training seconds summed over every start and resume, the hardware, the final
evaluation), ``commands.txt`` (every command line that started or resumed the run), ``loss.png``, and with
``--init`` ``init.json`` (the checkpoint it started from as it was then: path, sha256, the stages on its card).
``--resume`` continues from the train state and refuses another config. ``ans-debit train export`` turns a
finished run (and the runs it started from) into a shipped checkpoint with its card (``export``).

Scale-out: ``--device cuda``; under ``torchrun`` (WORLD_SIZE > 1) each process trains on its share of every
batch with DistributedDataParallel (gloo on CPU, nccl on GPU); rank 0 writes the files, and every rank
writes ``weights-rank<r>.sha256`` at the end so that the ranks can be checked to agree.

The run directory, its resume and the loop around the step are the trainers' common ones
(``ans_debit.training.scaffold``); this module holds the data, the model and the step.
"""

from __future__ import annotations

import hashlib
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ..base.errors import UserError
from .lineage import _sidecar, init_record, resume_difference, seconds_from_log
from .pairs import PoolConfig
from .scaffold import TrainingRun, hardware, run_steps


@dataclass(frozen=True)
class DataConfig:
    """Where the training pairs come from."""

    scenes_per_chunk: int = 4
    steps_per_chunk: int = 60
    workers: int = 1
    """Rendering processes."""
    prefetch: int = 2
    """Chunks rendered ahead."""
    mix_chunks: int = 4
    """Batches are drawn from the pairs of the current chunk and the ``mix_chunks - 1`` before it: 16 scenes
    instead of 4 (with one chunk, every 60 steps saw 4 apartments only and the visibility bias followed
    them: held-out v MAE swung between 0.18 and 0.31 from one evaluation to the next)."""
    pool: PoolConfig = field(default_factory=lambda: PoolConfig(goals=6))
    croco_min_overlap: float = 0.4
    balance_v: float = 0.0
    """RPEV: share of each batch drawn evenly over the bins of v* (module docstring); with ``group_views``, the
    pairs' loss weights instead."""
    group_views: int = 0
    """RPEV, in-batch pair reuse: batches of groups of this many views of one apartment (even, at least 4),
    every ordered pair of a group labelled and trained on; ``batch_size`` then counts views (module
    docstring). 0: separate (view, goal view) pairs."""
    val_scenes: int = 4
    """Held-out val apartments for the periodic evaluation..."""
    val_pairs: int = 240
    """...and the number of fixed pairs drawn from them."""
    v2_share: float = 0.0
    """The share of training scenes from generator v2 (``sim.procedural_v2``); val stays v1's."""
    v3_share: float = 0.0
    """The share of training scenes from generator v3 (``sim.procedural_v3``, plain interiors: floor plans,
    one surface for a building, untextured); ``v2_share + v3_share`` at most 1."""
    v4_share: float = 0.0
    """The share from generator v4 (``sim.procedural_v4``, scanned floor plans extruded as ROS maps);
    ``v2_share + v3_share + v4_share`` at most 1."""


# ------------------------------------------------------------------------------------------ data
def chunk_scenes(
    seed: int, c: int, n: int, v2_share: float = 0.0, v3_share: float = 0.0, v4_share: float = 0.0
) -> list[str]:
    from ..sim.scenes import training_scenes

    return training_scenes(0x7C0, seed, c, n, v2_share, v3_share=v3_share, v4_share=v4_share)


def _chunk_job(args) -> dict:
    """Render and label chunk c (a pure function of its arguments)."""
    task, seed, c, data_dict = args
    from ..sim.camera import CameraConfig
    from ..sim.labels import correspondence, visibility
    from ..sim.scenes import load_scene
    from .pairs import render_pool

    data = DataConfig(
        **{
            **data_dict,
            "pool": PoolConfig(**{**data_dict["pool"], "camera": CameraConfig(**data_dict["pool"]["camera"])}),
        }
    )
    rgbs, a_idx, b_idx, labels, groups, group_labels = [], [], [], [], [], []
    offset = 0
    scenes = chunk_scenes(seed, c, data.scenes_per_chunk, data.v2_share, data.v3_share, data.v4_share)
    for k, sid in enumerate(scenes):
        pool = render_pool(load_scene(sid), data.pool, int(np.random.SeedSequence([seed, c, k]).generate_state(1)[0]))
        rgbs.append(pool.rgb)
        if task == "rpev" and data.group_views:
            rng = np.random.default_rng(np.random.SeedSequence([0x6A0, seed, c, k]))
            for members in view_groups(pool, data.group_views, rng):
                groups.append(offset + members)
                group_labels.append(label_group(pool, members))
        elif task == "rpev":
            for i in np.nonzero(pool.part >= 0)[0]:
                g = int(pool.goal[i])
                t, R, v = pool.label(int(i), g)
                views = (pool.depth[i], float(pool.hfov[i]), pool.T[i], pool.depth[g], float(pool.hfov[g]), pool.T[g])
                covis = visibility(*views).patches
                corr = correspondence(*views)
                a_idx.append(offset + int(i)), b_idx.append(offset + g)
                labels.append((*t, *R.reshape(-1), v, *covis.reshape(-1), *corr))
        else:
            for g in np.nonzero(pool.part < 0)[0]:
                group = [int(i) for i in np.nonzero(pool.goal == g)[0]]
                vis = {(i, j): pool.label(i, j)[2] for i in group for j in group if i != j}
                for (i, j), v in vis.items():
                    if min(v, vis[(j, i)]) >= data.croco_min_overlap:
                        a_idx.append(offset + i), b_idx.append(offset + j)
        offset += len(pool.rgb)
    out = {
        "rgb": np.concatenate(rgbs),
        "a": np.array(a_idx, np.int64),
        "b": np.array(b_idx, np.int64),
        "labels": np.array(labels, np.float32).reshape(len(labels), -1) if labels else np.zeros((0, 13), np.float32),
    }
    if data.group_views and task == "rpev":
        out["groups"] = np.stack(groups).astype(np.int64)
        out["group_labels"] = np.stack(group_labels).astype(np.float32)
    return out


def ordered_pairs(g: int) -> tuple[np.ndarray, np.ndarray]:
    """(obs, goal) positions of every ordered pair of distinct views of a group of ``g``, in row-major order."""
    i, j = np.nonzero(~np.eye(g, dtype=bool))
    return i, j


def view_groups(pool, g: int, rng) -> list[np.ndarray]:
    """Groups of ``g`` view indices of one apartment's pool for in-batch pair reuse: the paths are paired up
    (in a random order; an odd one out is paired with a random other), and each pair of paths A, B gives
    groups of A's goal view with g/2 - 1 of A's views and B's goal view with g/2 - 1 of B's, until one path
    runs out. Pairs within a path are the DEBiT pairs and their neighbours (many overlap); pairs across the
    two paths are views of the same apartment, the same wallpapers and furniture, that mostly do not overlap:
    the hard negatives. A pool with a single path gives groups of that path alone."""
    goals = [int(x) for x in np.nonzero(pool.part < 0)[0]]
    views = {q: [int(x) for x in np.nonzero((pool.goal == q) & (pool.part >= 0))[0]] for q in goals}
    h = g // 2 - 1
    order = [goals[x] for x in rng.permutation(len(goals))]
    couples = [order[x : x + 2] for x in range(0, len(order) - 1, 2)]
    if len(order) % 2 and len(order) > 1:
        couples.append([order[-1], order[int(rng.integers(0, len(order) - 1))]])
    out = []
    if len(order) == 1:  # one path: groups of g - 1 of its views with its goal view
        vs = [views[order[0]][x] for x in rng.permutation(len(views[order[0]]))]
        for s in range(0, len(vs) - (g - 1) + 1, g - 1):
            out.append(np.array([order[0], *vs[s : s + g - 1]]))
        return out
    for qa, qb in couples:
        va = [views[qa][x] for x in rng.permutation(len(views[qa]))]
        vb = [views[qb][x] for x in rng.permutation(len(views[qb]))]
        for s in range(0, min(len(va), len(vb)) - h + 1, h):
            out.append(np.array([qa, *va[s : s + h], qb, *vb[s : s + h]]))
    return out


def label_group(pool, members: np.ndarray) -> np.ndarray:
    """The labels of every ordered pair of a group (``ordered_pairs`` order): (t, R, v*, co-visibility,
    correspondence) as for separate pairs, each visibility computed once for both of its uses."""
    from ..sim.labels import correspondence, relative_pose, visibility

    def view(x):
        return pool.depth[x], float(pool.hfov[x]), pool.T[x]

    m = [int(x) for x in members]
    vis = {(a, b): visibility(*view(a), *view(b)) for a in m for b in m if a != b}  # b's view of a's pixels
    rows = []
    for i, j in zip(*ordered_pairs(len(m))):
        o, q = m[i], m[j]
        rp = relative_pose(pool.T[o], pool.T[q])
        corr = correspondence(*view(o), *view(q))
        rows.append((*rp.t, *rp.R.reshape(-1), vis[(q, o)].v, *vis[(o, q)].patches.reshape(-1), *corr))
    return np.array(rows, np.float32)


def to_tensor(rgb: np.ndarray):
    import torch

    from perception.model import Binocular

    return Binocular.preprocess(torch.from_numpy(np.ascontiguousarray(rgb)))


def merge_chunks(chunks) -> dict:
    """One chunk of the pairs of several (image indices shifted)."""
    chunks = list(chunks)
    if len(chunks) == 1:
        return chunks[0]
    offs = np.cumsum([0] + [len(c["rgb"]) for c in chunks[:-1]])
    out = {
        "rgb": np.concatenate([c["rgb"] for c in chunks]),
        "a": np.concatenate([c["a"] + o for c, o in zip(chunks, offs)]),
        "b": np.concatenate([c["b"] + o for c, o in zip(chunks, offs)]),
        "labels": np.concatenate([c["labels"] for c in chunks]),
    }
    if "groups" in chunks[0]:
        out["groups"] = np.concatenate([c["groups"] + o for c, o in zip(chunks, offs)])
        out["group_labels"] = np.concatenate([c["group_labels"] for c in chunks])
    return out


def make_batch(
    task: str,
    chunk: dict,
    step: int,
    seed: int,
    batch_size: int,
    mask_ratio: float,
    n_patches: int,
    rank: int = 0,
    world: int = 1,
    balance_v: float = 0.0,
) -> dict:
    """Batch ``step`` from its chunk (seeded by (seed, step)); with several ranks, this rank's share."""
    import torch

    rng = np.random.default_rng(np.random.SeedSequence([0xBA7, seed, step]))
    if "groups" in chunk:
        return group_batch(chunk, rng, batch_size, rank, world, balance_v)
    n = len(chunk["a"])
    if n == 0:
        raise ValueError("a chunk without pairs; render more goals per scene")
    idx = rng.integers(0, n, batch_size)
    if task == "rpev" and balance_v > 0:
        idx = balanced(idx, chunk["labels"][:, 12], balance_v, rng)
    keep = None
    if task == "croco":
        n_keep = max(1, int(round(n_patches * (1.0 - mask_ratio))))
        order = np.argsort(rng.random((batch_size, n_patches)), axis=1)
        keep = np.zeros((batch_size, n_patches), bool)
        np.put_along_axis(keep, order[:, :n_keep], True, axis=1)
    idx = idx[rank::world]
    a, b = chunk["rgb"][chunk["a"][idx]], chunk["rgb"][chunk["b"][idx]]
    if task == "croco":
        return {"img1": to_tensor(a), "img2": to_tensor(b), "keep": torch.from_numpy(keep[rank::world])}
    return {"obs": to_tensor(a), "goal": to_tensor(b), **_label_dict(torch.from_numpy(chunk["labels"][idx]))}


def _label_dict(lab) -> dict:
    out = {"t": lab[:, :3], "R": lab[:, 3:12].reshape(-1, 3, 3), "v": lab[:, 12]}
    if lab.shape[1] > 13:
        n = (lab.shape[1] - 13) // 2
        out["covis"] = lab[:, 13 : 13 + n]
        out["corr"] = lab[:, 13 + n :].long()
    return out


def group_batch(chunk: dict, rng, batch_size: int, rank: int, world: int, balance_v: float) -> dict:
    """In-batch pair reuse: ``batch_size / G`` groups of G views drawn uniformly from the chunk, this rank's
    share of them; ``views`` (V, 3, S, S), every ordered pair of each group (``obs_idx``, ``goal_idx`` into
    the views) with its labels, and with ``balance_v`` > 0 the pairs' loss weights ``w`` (``pair_weights``)."""
    import torch

    groups = chunk["groups"]
    g = groups.shape[1]
    if batch_size % g:
        raise ValueError(f"--batch-size {batch_size} is not a multiple of --group-views {g}")
    if len(groups) == 0:
        raise ValueError("a chunk without view groups; render more goals per scene")
    pick = rng.integers(0, len(groups), batch_size // g)[rank::world]
    oi, gi = ordered_pairs(g)
    base = (np.arange(len(pick)) * g)[:, None]
    lab = chunk["group_labels"][pick].reshape(-1, chunk["group_labels"].shape[-1])
    out = {
        "views": to_tensor(chunk["rgb"][groups[pick].reshape(-1)]),
        "obs_idx": torch.from_numpy((base + oi[None]).reshape(-1)),
        "goal_idx": torch.from_numpy((base + gi[None]).reshape(-1)),
        **_label_dict(torch.from_numpy(lab)),
    }
    if balance_v > 0:
        out["w"] = torch.from_numpy(pair_weights(lab[:, 12], balance_v).astype(np.float32))
    return out


def pair_weights(v: np.ndarray, share: float) -> np.ndarray:
    """Loss weights that make the pairs of a batch count as ``balanced`` draws would: a pair of v* bin b
    weighs q_b / p_b, where p_b is the bin's share of the batch and q_b = (1 - share) p_b + share / (non-empty
    bins). The weights average 1."""
    bins = v_bin(v)
    p = np.bincount(bins, minlength=len(V_BINS) + 1) / len(v)
    q = (1.0 - share) * p + share * (p > 0) / max(int((p > 0).sum()), 1)
    return (q / np.where(p > 0, p, 1.0))[bins]


V_BINS = (0.0, 0.25, 0.5, 0.75)
"""Upper edges of the first four v* bins for ``balance_v``: {0}, (0, 0.25], (0.25, 0.5], (0.5, 0.75], above."""


def v_bin(v: np.ndarray) -> np.ndarray:
    return np.searchsorted(np.asarray(V_BINS), v, side="left")


def balanced(idx: np.ndarray, v: np.ndarray, share: float, rng) -> np.ndarray:
    """``idx`` with its first round(share * len) entries redrawn: a bin of v* uniformly among the
    non-empty ones, then a pair of that bin uniformly."""
    k = int(round(share * len(idx)))
    if k == 0:
        return idx
    bins = v_bin(v)
    members = [np.nonzero(bins == b)[0] for b in range(len(V_BINS) + 1)]
    members = [m for m in members if len(m)]
    idx = idx.copy()
    for r, b in enumerate(rng.integers(0, len(members), k)):
        idx[r] = members[b][rng.integers(0, len(members[b]))]
    return idx


# ------------------------------------------------------------------------------------- evaluation
def val_data(task: str, data: DataConfig, seed: int) -> dict:
    """Fixed held-out pairs from the first ``val_scenes`` val apartments (same every run and step)."""
    from ..sim.scenes import split_scene_ids
    from .pairs import build_pools, pairs_from_pools

    pools = build_pools(split_scene_ids("val")[: data.val_scenes], data.pool, seed=1000 + seed)
    ps, _ = pairs_from_pools(pools, min(data.val_pairs, sum(int((p.part >= 0).sum()) for p in pools.values())), seed)
    if task == "rpev":
        return {"ps": ps}
    # CroCo: the goal view and each view on the path's first two parts, with fixed masks
    rng = np.random.default_rng(np.random.SeedSequence([0xEA1, seed]))
    near = ps.part <= 1
    keep = np.zeros((int(near.sum()), 49), bool)
    for r in range(len(keep)):
        keep[r, rng.permutation(49)[: max(1, int(round(49 * 0.1)))]] = True
    return {"img1": ps.goal[near], "img2": ps.obs[near], "keep": keep}


def evaluate_model(model, task: str, val: dict, tau: float) -> dict:
    import torch

    from perception.rpev_metrics import evaluate
    from perception.train import croco_loss

    from .pairs import PART_NAMES

    model.eval()
    with torch.no_grad():
        if task == "croco":
            losses = []
            for s in range(0, len(val["keep"]), 32):
                i1, i2 = to_tensor(val["img1"][s : s + 32]), to_tensor(val["img2"][s : s + 32])
                k = torch.from_numpy(val["keep"][s : s + 32])
                losses.append(float(croco_loss(model.croco(i1, i2, k), i1, k)) * len(k))
            return {"val_croco_loss": sum(losses) / max(len(val["keep"]), 1)}
        ps = val["ps"]
        out = {"t": [], "R": [], "v": []}
        for s in range(0, len(ps.v), 32):
            r = model.rpev(to_tensor(ps.obs[s : s + 32]), to_tensor(ps.goal[s : s + 32]))
            out["t"].append(r.t.numpy()), out["R"].append(r.R.numpy()), out["v"].append(r.v.numpy())
    pred = {k: np.concatenate(v).astype(float) for k, v in out.items()}
    res = evaluate(pred, {"t": ps.t, "R": ps.R, "v": ps.v}, ps.part, PART_NAMES, tau=tau)
    sw = res["switch"]["0.5"]
    return {
        "pose_acc_1m10deg": res["pose_acc_1m10deg"],
        "pose_acc_2m20deg": res["pose_acc_2m20deg"],
        "vis_acc": res["vis_acc"],
        "vis_mae": res["vis_mae"],
        "switch_p_0.5": sw["precision"],
        "switch_r_0.5": sw["recall"],
    }


# ------------------------------------------------------------------------------------------ a run
def weights_sha256(model) -> str:
    h = hashlib.sha256()
    for k, v in sorted(model.state_dict().items()):
        h.update(k.encode())
        h.update(v.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


def build_model(cfg):
    from perception.checkpoints import CheckpointError, load
    from perception.config import variant
    from perception.model import Binocular

    croco = cfg.task == "croco"
    try:
        if cfg.init:
            # RPEV from a CroCo run, or with another kind of head: the RPEV head starts fresh
            side = _sidecar(cfg.init)
            had = (side.get("config") or {}).get("rpev_head", "flat")
            head = had if croco else cfg.rpev_head
            renew = not croco and ((side.get("train") or {}).get("task") == "croco" or had != head)
            return load(cfg.init, croco_head=croco, fresh=("rpev_head.",) if renew else (), rpev_head=head)
        return Binocular(
            variant(
                cfg.variant,
                croco_head=croco,
                rpev_head="flat" if croco else cfg.rpev_head,
                patch_embed=cfg.patch_embed,
            )
        )
    except (CheckpointError, ValueError) as e:
        raise UserError(str(e)) from None


def pairs_per_step(cfg, data: DataConfig) -> int:
    """Training pairs a step sees: the batch, or with in-batch pair reuse every ordered pair of its groups."""
    if cfg.task == "rpev" and data.group_views:
        return cfg.batch_size * (data.group_views - 1)
    return cfg.batch_size


def check_data(cfg, data: DataConfig) -> None:
    if data.group_views:
        if cfg.task != "rpev":
            raise UserError("--group-views is for train rpev (in-batch pair reuse), not for train croco")
        if data.group_views < 4 or data.group_views % 2:
            raise UserError(f"--group-views must be an even number of at least 4 (or 0), not {data.group_views}")
        if cfg.batch_size % data.group_views:
            raise UserError(
                f"with --group-views {data.group_views}, --batch-size counts views and must be a multiple of it "
                f"(not {cfg.batch_size})"
            )


def train(
    cfg, data: DataConfig, out: Path, resume: bool = False, show_progress: bool = True, command: str | None = None
) -> dict:
    """Run (or continue) a training run in ``out`` (module docstring); returns the final evaluation.
    ``command`` (the command line) is appended to ``commands.txt``."""
    import torch

    from perception.checkpoints import save
    from perception.train import freeze, make_optimizer, train_step

    try:
        cfg = cfg.check()
    except ValueError as e:
        raise UserError(str(e)) from None
    check_data(cfg, data)
    per_step = pairs_per_step(cfg, data)
    rank, world = _processes(cfg, data)
    out = Path(out)
    doc = {"train": asdict(cfg), "data": asdict(data)}
    init = (lambda: init_record(cfg.init)) if cfg.init else None
    with TrainingRun(out, doc, resume, command, resume_difference, init, rank) as run:
        torch.manual_seed(cfg.seed)
        model = build_model(cfg).to(cfg.device)
        freeze(model, cfg)
        opt = make_optimizer(model, cfg)
        step = run.restore(model, opt, seconds_from_log)
        net = model
        if world > 1:
            from torch.nn.parallel import DistributedDataParallel

            net = DistributedDataParallel(model)
        val = val_data(cfg.task, data, cfg.seed) if rank == 0 else None

        def one_step(chunk, step):
            batch = make_batch(
                cfg.task,
                chunk,
                step,
                cfg.seed,
                cfg.batch_size,
                cfg.mask_ratio,
                model.config.num_patches,
                rank,
                world,
                data.balance_v,
            )
            batch = {k: v.to(cfg.device) for k, v in batch.items()}
            logs = train_step(net, opt, batch, step, cfg, model.config.patch_size)
            return {k: round(v, 6) for k, v in logs.items()}, logs["loss"]

        def snapshot(step, extra):
            snap = out / "snapshots" / f"step-{step:07d}.safetensors"
            snap.parent.mkdir(exist_ok=True)
            save(model, snap, {"train": asdict(cfg), "steps": step, "pairs_seen": step * per_step, **extra})

        step, result, extra = run_steps(
            run,
            cfg,
            data,
            cfg.task,
            _chunk_job,
            one_step,
            lambda: evaluate_model(model, cfg.task, val, cfg.tau),
            model,
            opt,
            step,
            merge=merge_chunks,
            rate_name="pairs",
            per_step=per_step,
            desc=f"train {cfg.task}",
            bar_disable=None if show_progress else True,
            snapshot=snapshot,
        )
        if rank == 0:
            _finish(model, cfg, data, out, step, per_step, extra(), world, result)
        if world > 1:
            (out / f"weights-rank{rank}.sha256").write_text(weights_sha256(model) + "\n")
        return result


def _processes(cfg, data: DataConfig) -> tuple[int, int]:
    """(rank, world size) of this process (torchrun's environment; one process without it), the batch
    checked to split evenly over them, torch's threads set and the process group joined."""
    import torch

    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    if data.group_views and (cfg.batch_size // data.group_views) % world:
        raise UserError(
            f"the {cfg.batch_size // data.group_views} view groups a step are not a multiple of the {world} processes"
        )
    if cfg.batch_size % world:
        raise UserError(f"--batch-size {cfg.batch_size} is not a multiple of the {world} processes")
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    if world > 1:
        import torch.distributed as dist

        dist.init_process_group("nccl" if cfg.device.startswith("cuda") else "gloo")
    return rank, world


def _finish(model, cfg, data: DataConfig, out: Path, step: int, per_step: int, extra: dict, world: int, result) -> None:
    """The run's model.safetensors (with what it saw, where it ran and its final evaluation) and loss.png."""
    from perception.checkpoints import save
    from viz.figures import training_curves

    meta = {
        "train": asdict(cfg),
        "steps": step,
        "pairs_seen": step * per_step,
        "views_encoded": step * cfg.batch_size * (1 if data.group_views else 2),
        **extra,
        "processes": world,
        "hardware": hardware(cfg.device),
        "final_eval": result,
    }
    save(model, out / "model.safetensors", meta)
    training_curves(out / "loss.png", out / "log.csv", out / "eval.csv", cfg.task)


def default_out(task: str) -> Path:
    return Path("runs") / time.strftime(f"train-{task}-%Y%m%d-%H%M%S")
