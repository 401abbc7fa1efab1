"""``episodes generate | make-split | info | validate``."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ..base.errors import UserError
from .common import SEED, _add_scene_args, _check_out, _choice, _number, _scene_arg


# ----------------------------------------------------------------------------------------- episodes
def _bins(text: str) -> tuple[str, ...]:
    from ..sim.episodes import DIFFICULTY_BINS

    bins = tuple(b.strip() for b in text.split(",") if b.strip())
    if not bins:
        raise argparse.ArgumentTypeError(f"'{text}' names no difficulty bin; choose from {', '.join(DIFFICULTY_BINS)}")
    bad = [b for b in bins if b not in DIFFICULTY_BINS]
    if bad:
        raise argparse.ArgumentTypeError(f"unknown difficulty bin '{bad[0]}'; choose from {', '.join(DIFFICULTY_BINS)}")
    if len(set(bins)) != len(bins):
        raise argparse.ArgumentTypeError(f"'{text}' names a bin twice")
    return bins


def cmd_episodes_generate(args) -> int:
    from tqdm import tqdm

    from ..sim.episodes import EpisodeGenConfig, generate_episodes, generate_instance_episodes, write_episodes
    from ..sim.render import Renderer

    out = _check_out(args.out)
    scene = _scene_arg(args)
    gen = generate_instance_episodes if args.task == "instance_imagenav" else generate_episodes
    with tqdm(total=args.n, desc="episodes", unit="ep", disable=None) as bar:
        try:
            eps = gen(
                scene,
                args.n,
                args.seed,
                EpisodeGenConfig(bins=args.bins),
                renderer=Renderer(scene),
                progress=bar.update,
            )
        except ValueError as e:
            raise UserError(str(e)) from None
    _write_episodes(eps, out, write_episodes)
    print(f"wrote {len(eps)} episodes to {out}")
    return 0


def _write_episodes(eps, out: Path, write_episodes) -> None:
    try:
        write_episodes(eps, out)
    except OSError as e:
        raise UserError(f"cannot write '{out}': {e.strerror}") from None


def cmd_episodes_make_split(args) -> int:
    """The committed command that makes the shipped episode sets (one scene after another)."""
    from tqdm import tqdm

    from ..sim.episodes import EpisodeGenConfig, generate_episodes, generate_instance_episodes, write_episodes
    from ..sim.render import Renderer
    from ..sim.scenes import load_scene, split_scene_ids

    if (args.split is None) == (args.scene_ids is None):
        raise UserError("give either --split val|test or --scene-ids LIST (procedural scenes outside the splits)")
    out = _check_out(args.out)
    if args.scene_ids is not None:
        ids = _procedural_ids(args.scene_ids)
        name = "other"
    else:
        ids, name = split_scene_ids(args.split), args.split
        if args.scenes > len(ids):
            raise UserError(f"--scenes {args.scenes}: the {args.split} split has {len(ids)} scenes")
        ids = ids[: args.scenes]
    gen = generate_instance_episodes if args.task == "instance_imagenav" else generate_episodes
    eps = []
    for k, sid in enumerate(tqdm(ids, desc=f"{name} scenes", disable=None)):
        scene = load_scene(sid)
        eps += gen(
            scene,
            args.per_bin * len(args.bins),
            args.seed + k,
            EpisodeGenConfig(bins=args.bins),
            renderer=Renderer(scene),
            id_prefix=f"{name}-{scene.meta['seed']}-"
            if scene.meta["generator"] == "v1"
            else f"{name}-v2-{scene.meta['seed']}-",
        )
    _write_episodes(eps, out, write_episodes)
    print(f"wrote {len(eps)} episodes from {len(ids)} scenes to {out}")
    return 0


def _procedural_ids(text: str) -> list[str]:
    """``--scene-ids``: procedural scene ids, comma-separated (a range A-B of seeds stands for each seed)."""
    from ..sim.procedural import SCENE_PREFIX, expand_seed_range

    ids = []
    for part in (p.strip() for p in text.split(",")):
        if not part:
            continue
        try:
            expanded = expand_seed_range(part)
        except ValueError as e:
            raise UserError(f"--scene-ids: {e}, comma-separated") from None
        if expanded is None:
            raise UserError(
                f"--scene-ids: '{part}' is not a procedural scene id; write {SCENE_PREFIX}<seed> or "
                f"{SCENE_PREFIX}<first>-<last>, comma-separated"
            )
        ids += expanded
    if not ids:
        raise UserError(f"--scene-ids names no scene; write {SCENE_PREFIX}<seed>, comma-separated")
    if len(set(ids)) != len(ids):
        raise UserError("--scene-ids names a scene twice")
    return ids


def cmd_episodes_info(args) -> int:
    from ..sim.episodes import EpisodeFileError, episodes_info, read_episodes

    try:
        eps = read_episodes(args.file)
    except EpisodeFileError as e:
        raise UserError(str(e)) from None
    info = episodes_info(eps)
    if args.json:
        print(json.dumps(info))
    else:
        print(
            f"{info['count']} episodes in {info['num_scenes']} scenes; difficulty {info['difficulty']}; "
            f"geodesic {info['geodesic_distance_m']}"
        )
    return 0


def cmd_episodes_validate(args) -> int:
    """Every problem of an episode file: exit 0 when there is none, 1 otherwise."""
    from tqdm import tqdm

    from ..sim.episode_checks import file_problems, scene_problems
    from ..sim.scenes import load_scene

    eps, probs = file_problems(args.file, args.task)
    if eps and not args.no_scenes:
        with tqdm(total=len(eps), desc="checking on scenes", unit="ep", disable=True if args.json else None) as bar:
            probs += scene_problems(
                eps,
                args.file,
                lambda sid: load_scene(sid, up=args.up, scenes_dir=args.scenes_dir),
                args.geodesic_tolerance_m,
                args.geodesic_tolerance_rel,
                progress=bar.update,
            )
    if args.json:
        print(json.dumps({"file": args.file, "episodes": len(eps), "problems": [p._asdict() for p in probs]}))
    else:
        for p in probs:
            print(p)
        print(f"{args.file}: {len(eps)} episodes read, {len(probs)} problem{'s' if len(probs) != 1 else ''}")
    return 1 if probs else 0


def _add_episodes(sub) -> None:
    from ..sim.scenes import VAL_SEEDS

    e = sub.add_parser("episodes", help="episode sets").add_subparsers(dest="episodes_command", required=True)
    task = _choice("task", ("imagenav", "instance_imagenav"))
    g = e.add_parser("generate", help="generate episodes in one scene")
    _add_scene_args(g)
    g.add_argument("--n", type=_number(int, 1, 1_000_000), required=True, help="number of episodes")
    g.add_argument("--seed", type=SEED, required=True)
    g.add_argument("--out", required=True, help="episode file (.json.gz)")
    g.add_argument(
        "--bins",
        type=_bins,
        default=("easy", "medium", "hard"),
        help="difficulty bins, comma-separated (easy, medium, hard, extra)",
    )
    g.add_argument("--task", type=task, default="imagenav")
    g.set_defaults(func=cmd_episodes_generate)
    ms = e.add_parser("make-split", help="the shipped episode set of a split (scenes of the split, per-bin counts)")
    ms.add_argument("--split", type=_choice("split", ("val", "test")), default=None)
    ms.add_argument(
        "--scene-ids",
        default=None,
        help="instead of a split: procedural scenes, comma-separated, e.g. procedural:v1/50000-50013 "
        "(scene k draws with seed + k, as a split's scenes do)",
    )
    ms.add_argument("--task", type=task, default="imagenav")
    ms.add_argument("--scenes", type=_number(int, 1, 100), default=len(VAL_SEEDS))
    ms.add_argument("--per-bin", type=_number(int, 1, 100_000), default=10)
    ms.add_argument("--bins", type=_bins, default=("easy", "medium", "hard"))
    ms.add_argument("--seed", type=SEED, default=0)
    ms.add_argument("--out", required=True)
    ms.set_defaults(func=cmd_episodes_make_split)
    i = e.add_parser("info", help="count, scenes, difficulty histogram, geodesic statistics")
    i.add_argument("file")
    i.add_argument("--json", action="store_true")
    i.set_defaults(func=cmd_episodes_info)
    va = e.add_parser("validate", help="check an episode file (and each episode on its scene); list every problem")
    va.add_argument("file")
    va.add_argument("--task", type=task, default=None, help="the task the file must hold (default: inferred)")
    va.add_argument("--scenes-dir", default=None, help="where the mesh files named by the episodes live")
    va.add_argument("--up", type=_choice("up axis", ("y", "z")), default="y", help="up axis of those meshes")
    va.add_argument("--no-scenes", action="store_true", help="check the file only, without loading scenes")
    va.add_argument("--geodesic-tolerance-m", type=_number(float, 0), default=0.3)
    va.add_argument("--geodesic-tolerance-rel", type=_number(float, 0), default=0.1)
    va.add_argument("--json", action="store_true")
    va.set_defaults(func=cmd_episodes_validate)
