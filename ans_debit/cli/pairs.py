"""``pairs make`` and ``eval rpev``: pair sets for the goal detector, and a detector's relative pose and
visibility metrics on one (its parsers are ``cli.evaluation``'s)."""

from __future__ import annotations

import json
from pathlib import Path

from ..base.errors import UserError


def _scene_list(args) -> list[str]:
    """``--scenes``: scene ids, procedural ranges (``procedural:v4/60000-60013``) and files, in order; else the
    split's first ``--max-scenes``."""
    from ..sim.procedural import expand_seed_range
    from ..sim.scenes import split_scene_ids

    if args.scenes:
        ids: list[str] = []
        for part in (s.strip() for s in args.scenes.split(",")):
            if not part:
                continue
            try:
                ids += expand_seed_range(part) or [part]
            except ValueError as e:
                raise UserError(f"--scenes: {e}") from None
        if not ids:
            raise UserError("--scenes names no scene; give scene ids, procedural ranges or files, comma-separated")
        return ids
    return split_scene_ids(args.split)[: args.max_scenes]


def _pair_set(args, show_progress=True):
    """The pair set of an eval command: a folder, or pairs made on the fly from scenes."""
    from ..training.pairs import read_negatives, read_pair_set

    if args.pairs_dir:
        try:
            ps, meta = read_pair_set(args.pairs_dir)
            negatives = read_negatives(args.pairs_dir)
        except ValueError as e:
            raise UserError(str(e)) from None
        return ps, {**meta, **({"negatives": negatives} if negatives is not None else {})}
    return _make_pairs(args, show_progress)


def _make_pairs(args, show_progress=True):
    from dataclasses import asdict

    from tqdm import tqdm

    from ..sim.meshio import SceneLoadError
    from ..training.pairs import PoolConfig, PoolError, build_pools, negatives_from_pools, pairs_from_pools

    scenes = _scene_list(args)
    cfg = PoolConfig(goals=args.goals, goal_camera=args.goal_camera)
    try:
        with tqdm(total=len(scenes), desc="view pools", unit="scene", disable=None if show_progress else True) as bar:
            pools = build_pools(
                scenes,
                cfg,
                args.seed,
                workers=args.workers,
                up=args.up,
                scenes_dir=args.scenes_dir,
                progress=bar.update,
            )
        ps, names = pairs_from_pools(pools, args.pairs, args.seed)
        n_neg = args.pairs // 2 if args.negatives is None else args.negatives
        negatives = negatives_from_pools(pools, n_neg, args.seed) if n_neg else None
    except SceneLoadError as e:
        raise UserError(str(e)) from None
    except PoolError as e:
        raise UserError(str(e)) from None
    meta = {"pool_config": asdict(cfg), "seed": args.seed, "scenes": names, "pairs": len(ps.v)}
    return ps, {**meta, **({"negatives": negatives} if negatives is not None else {})}


def cmd_pairs_make(args) -> int:
    from ..training.pairs import write_pair_set

    out = Path(args.out)
    if out.exists() and any(out.iterdir()):
        raise UserError(f"'{out}' already exists and is not empty; choose another --out")
    ps, meta = _make_pairs(args)
    negatives = meta.pop("negatives", None)
    try:
        doc = write_pair_set(out, ps, meta.pop("scenes"), meta, negatives)
    except OSError as e:
        raise UserError(f"cannot write the pair set to '{out}': {e.strerror}") from None
    keys = ("pairs", "per_part", "v_mean", "v_positive_fraction", "sha256", "same_apartment_negatives")
    print(json.dumps({k: doc[k] for k in keys if k in doc}))
    return 0


def cmd_eval_rpev(args) -> int:
    from perception.rpev_metrics import evaluate, negative_scores

    from ..base.rundir import dumps
    from ..training import predictors as P
    from ..training.pairs import PART_NAMES

    checkpoint, cal = _rpev_source(args)
    ps, meta = _pair_set(args, not args.json)
    negatives = meta.pop("negatives", None)
    name = args.predictor or "debit"
    predict = _rpev_predict(name, checkpoint, quiet=True if args.json else None)
    raw = predict(ps, "predictions")
    pred = raw
    if cal is not None:
        from perception.calibration import apply

        pred = {**raw, "t": apply(raw["t"], cal)}
    labels = {"t": ps.t, "R": ps.R, "v": ps.v}
    res = evaluate(pred, labels, ps.part, PART_NAMES, tau=args.tau)
    res.update(predictor=name, sees_depth=P.SEES_DEPTH[name], checkpoint=checkpoint, pairs_sha256=meta.get("sha256"))
    if cal is not None:
        res["range_calibration"] = str(args.range_calibration)
    if args.calibration_out:
        _write_calibration(args, raw, ps, name, checkpoint, meta)
    neg = predict(negatives, "same-apartment negatives") if negatives is not None else None
    neg_v = neg["v"] if neg is not None else None
    if neg_v is not None:
        res["same_apartment_negatives"] = negative_scores(neg_v)
    if args.profile_out:
        from ..agent.noise_profile import make_profile

        prof = make_profile(
            pred,
            ps,
            neg_v,
            source=f"{name} {checkpoint or ''} on {meta.get('sha256', '')[:12]}",
            negatives_t=None if neg is None else neg["t"],
        )
        _write_json(args.profile_out, prof, "the profile")
    if args.out:
        _rpev_figures(Path(args.out), name, pred, ps, res, args.tau)
    print(
        dumps(res)
        if args.json
        else dumps(
            {k: res[k] for k in ("predictor", "pairs", "pose_acc_1m10deg", "pose_acc_2m20deg", "vis_acc", "vis_mae")}
        )
    )
    return 0


def _rpev_source(args):
    """The checkpoint to evaluate (the shipped encoder unless one is named; None for a --predictor) and the
    range calibration to apply to it (None)."""
    if args.checkpoint and args.predictor:
        raise UserError("give --checkpoint FILE or --predictor NAME (constant, oracle, matching), not both")
    checkpoint = args.checkpoint
    if not args.predictor:
        from perception.checkpoints import CheckpointError, resolve

        try:  # no choice: the shipped encoder
            checkpoint = str(resolve(args.checkpoint))
        except CheckpointError as e:
            raise UserError(str(e)) from None
    cal = None
    if args.range_calibration:
        from perception.calibration import CalibrationError, load

        if args.predictor:
            raise UserError("--range-calibration applies to a DEBiT checkpoint, not to --predictor")
        try:
            cal = load(args.range_calibration)
        except CalibrationError as e:
            raise UserError(str(e)) from None
    return checkpoint, cal


def _rpev_predict(name: str, checkpoint: str | None, quiet):
    """predict(pairs, what) -> the predictor's (t, R, v) for every pair, with a progress bar."""
    from tqdm import tqdm

    from ..training import predictors as P

    def predict(pairs, what: str) -> dict:
        with tqdm(total=len(pairs.v), desc=f"{name} {what}", unit="pair", disable=quiet) as bar:
            if name == "oracle":
                return P.predict_oracle(pairs)
            if name == "constant":
                return P.predict_constant(pairs, P.train_pairs())
            if name == "matching":
                return P.predict_matching(pairs, P.calibrated_matching_config(P.train_pairs()), progress=bar.update)
            from perception.checkpoints import CheckpointError

            try:
                return P.predict_checkpoint(pairs, checkpoint, progress=bar.update)
            except CheckpointError as e:
                raise UserError(str(e)) from None

    return predict


def _write_json(path, doc: dict, what: str) -> None:
    from ..base.rundir import atomic_write_text, dumps

    try:
        atomic_write_text(Path(path), dumps(doc, indent=2) + "\n")
    except OSError as e:
        raise UserError(f"cannot write {what} to '{path}': {e.strerror}") from None


def _write_calibration(args, raw: dict, ps, name: str, checkpoint: str | None, meta: dict) -> None:
    """--calibration-out: the range calibration fitted to these predictions, with where they came from."""
    import numpy as np

    from perception.calibration import CalibrationError, fit

    from ..base.rundir import file_sha

    try:
        doc = fit(
            raw["t"],
            ps.t,
            ps.v,
            np.asarray(raw["v"]),
            tau=args.tau,
            min_v=args.calibration_min_v,
            per_knot=args.calibration_per_knot,
        )
    except CalibrationError as e:
        raise UserError(str(e)) from None
    doc.update(
        predictor=name,
        checkpoint=checkpoint,
        checkpoint_sha256=file_sha(Path(checkpoint)) if checkpoint else None,
        pairs_sha256=meta.get("sha256"),
    )
    _write_json(args.calibration_out, doc, "the calibration")


def _rpev_figures(out: Path, name: str, pred: dict, ps, res: dict, tau: float) -> None:
    """--out: the predictions' figure (PNG) and the metrics (JSON)."""
    import numpy as np

    from perception.rpev_metrics import rotation_error_deg
    from viz.figures import rpev_figure

    from ..base.rundir import dumps

    out.mkdir(parents=True, exist_ok=True)
    t_err = np.linalg.norm(pred["t"] - ps.t, axis=1)
    r_err = rotation_error_deg(np.asarray(pred["R"]), ps.R.astype(float))
    rpev_figure(out / f"rpev-{name}.png", name, np.asarray(pred["v"]), ps.v, t_err, r_err, ps.geodesic, ps.v > tau)
    (out / f"rpev-{name}.json").write_text(dumps(res, indent=2) + "\n")
