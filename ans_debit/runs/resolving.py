"""A run's config resolved before anything is written (``resolve``): the episode set loaded and checked, the
selection (stratified order, ``--episode-ids``), the perception's confirm ratio filled in, and the content
hashes of the set and of every checkpoint, calibration and profile the run reads, all recorded in its
config.json. The runner (``ans_debit.runs.runner``) and the sweeps start from it."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from tqdm import tqdm

from ..agent.config import with_confirm_ratio
from ..base.configtools import ConfigError
from ..base.errors import UserError
from ..sim.episodes import Episode
from .config import RunConfig, check
from .episode_sets import content_sha256, stratified_order, train_episodes


def _load_set(cfg: RunConfig) -> list[Episode]:
    from ..sim.envs import shipped_episodes
    from ..sim.episode_checks import file_problems, summarize_problems

    e = cfg.episodes
    if e.file is not None:
        eps, probs = file_problems(e.file, e.task)
        if probs:
            raise UserError(summarize_problems(probs, e.file))
        return eps
    if e.split == "train":
        return train_episodes(e.num_episodes or 100, cfg.seed, e.task)
    try:
        return shipped_episodes(e.split, e.task)
    except ValueError as err:
        raise UserError(str(err)) from None


def _check_on_scenes(cfg: RunConfig, episodes: list[Episode], show_progress: bool) -> None:
    from ..sim.episode_checks import scene_problems, summarize_problems
    from ..sim.scenes import load_scene

    e = cfg.episodes
    with tqdm(total=len(episodes), desc="checking episodes", unit="ep", disable=None if show_progress else True) as bar:
        probs = scene_problems(
            episodes,
            e.file,
            lambda sid: load_scene(sid, up=e.up, scenes_dir=e.scenes_dir, scale=e.scale),
            e.geodesic_tolerance_m,
            e.geodesic_tolerance_rel,
            progress=bar.update,
        )
    if probs:
        raise UserError(summarize_problems(probs, e.file))


def resolve(cfg: RunConfig, show_progress: bool = False) -> tuple[RunConfig, list[Episode]]:
    """Check ``cfg``, select its episodes (stratified order, ``episode_sets``) and record the resolved
    fields (set size, count, hashes). Nothing is written."""
    from ..sim.meshio import SceneLoadError
    from ..sim.scenes import resolve_scene_path

    try:
        check(cfg)
    except ConfigError as err:
        raise UserError(str(err)) from None
    e = cfg.episodes
    if e.file is not None and e.split is not None:
        cfg = replace(cfg, episodes=replace(e, split=None))
        e = cfg.episodes
    full = _load_set(cfg)
    n = len(full) if e.num_episodes is None else e.num_episodes
    if n > len(full):
        where = f"'{e.file}'" if e.file else f"the {e.task} {e.split} set"
        raise UserError(
            f"--episodes {n} asks for more episodes than {where} holds ({len(full)}); ask for at most "
            f"{len(full)}, or leave --episodes out to run them all"
        )
    selected = stratified_order(full)[:n]
    chosen_ids(e.ids, selected)  # unknown ids: a one-line error before anything runs
    for spec in sorted({ep.scene_id for ep in selected}):  # cheap: names only
        try:
            resolve_scene_path(spec, e.scenes_dir)
        except SceneLoadError as err:
            raise UserError(str(err)) from None
    if e.file is not None:
        _check_on_scenes(cfg, selected, show_progress)
    resolved = replace(
        e,
        set_size=len(full),
        count=n,
        set_sha256=content_sha256(full),
        selected_sha256=content_sha256(selected),
    )
    cfg = replace(cfg, episodes=resolved)
    cfg = replace(cfg, agent=with_confirm_ratio(cfg.agent))  # recorded: the value the run used
    if cfg.agent.perception == "debit":
        cfg = replace(
            cfg,
            agent=replace(
                cfg.agent, debit=replace(cfg.agent.debit, checkpoint_sha256=_checkpoint_sha(cfg.agent.debit.checkpoint))
            ),
        )
    a = cfg.agent
    if a.perception == "debit" and a.debit.verify_checkpoint:
        sha = _checkpoint_sha(a.debit.verify_checkpoint)
        a = replace(a, debit=replace(a.debit, verify_checkpoint_sha256=sha))
    if a.perception == "debit" and a.debit.range_calibration:
        from perception.calibration import CalibrationError, load

        try:
            load(a.debit.range_calibration)
        except CalibrationError as err:
            raise UserError(str(err)) from None
        from ..base.rundir import file_sha

        a = replace(a, debit=replace(a.debit, range_calibration_sha256=file_sha(Path(a.debit.range_calibration))))
    if a.kind == "ans" and a.perception == "oracle" and a.oracle.profile:
        from ..agent.noise_profile import ProfileError, read_profile

        try:
            read_profile(a.oracle.profile)
        except ProfileError as err:
            raise UserError(str(err)) from None
        from ..base.rundir import file_sha

        a = replace(a, oracle=replace(a.oracle, profile_sha256=file_sha(Path(a.oracle.profile))))
    if a.kind == "ans" and a.mapper == "learned":
        sha = _mapping_checkpoint_sha(a.learned.checkpoint, "mapper.safetensors", "mapper", cfg)
        a = replace(a, learned=replace(a.learned, checkpoint_sha256=sha))
    if a.kind == "ans" and a.pose == "corrected" and a.correction.estimator:
        sha = _mapping_checkpoint_sha(a.correction.estimator_checkpoint, "pose-estimator.safetensors", "pose", cfg)
        a = replace(a, correction=replace(a.correction, estimator_sha256=sha))
    if a.kind == "ans" and a.policy == "learned":
        a = replace(
            a, policy_net=replace(a.policy_net, checkpoint_sha256=_policy_checkpoint_sha(a.policy_net.checkpoint))
        )
    return replace(cfg, agent=a), selected


def _policy_checkpoint_sha(path: str | None) -> str:
    """SHA-256 of the learned global policy's checkpoint (and its JSON) after checking that it loads; a
    one-line error otherwise, before anything is written."""
    from mapping.checkpoints import resolve
    from perception.checkpoints import CheckpointError
    from planning.learned import SHIPPED

    from ..agent.components import global_policy_model
    from ..base.rundir import file_sha

    try:
        p = resolve(path, SHIPPED)
        global_policy_model(str(p))
    except CheckpointError as e:
        raise UserError(f"{e} (another one: --set agent.policy_net.checkpoint=FILE)") from None
    return file_sha(p) + file_sha(p.with_suffix(".json"))[:16]


def chosen_ids(ids: str | None, episodes: list[Episode]) -> set[int] | None:
    """The indices of the episodes named by ``episodes.ids`` (``--episode-ids``, comma-separated ids) in the
    selection ``episodes``; None: all of them. An id that is not there is a one-line error."""
    if ids is None:
        return None
    want = [x.strip() for x in ids.split(",") if x.strip()]
    if not want:
        raise UserError("--episode-ids names no episode; give comma-separated episode ids (see episodes.jsonl)")
    if len(set(want)) != len(want):
        raise UserError("--episode-ids names an episode twice")
    index = {ep.episode_id: i for i, ep in enumerate(episodes)}
    missing = [x for x in want if x not in index]
    if missing:
        raise UserError(
            f"--episode-ids: '{missing[0]}' is not among the {len(episodes)} selected episodes (the same --episodes "
            f"and episode set as the full run, whose episodes.jsonl lists the ids)"
        )
    return {index[x] for x in want}


def _mapping_checkpoint_sha(path: str | None, default: str, kind: str, cfg: RunConfig) -> str:
    """SHA-256 of a learned mapper's or pose estimator's checkpoint (and its JSON), after checking that it
    loads and (mapper) fits the camera; a one-line error otherwise, before anything is written."""
    from mapping.checkpoints import WEIGHTS, load_model, resolve
    from mapping.pose_estimator import PoseEstimator, PoseEstimatorConfig
    from perception.checkpoints import CheckpointError

    from ..base.rundir import file_sha

    try:
        p = resolve(path, WEIGHTS / default)
        if kind == "mapper":
            from ..agent.components import LearnedMapper
            from ..agent.config import LearnedMapperSettings

            # loads it (once per process: the episodes reuse it) and checks it against the camera
            LearnedMapper(LearnedMapperSettings(checkpoint=str(p), threads=0), cfg.env.camera)
        else:
            load_model(p, "pose", PoseEstimatorConfig, PoseEstimator)
    except (CheckpointError, ValueError) as e:
        key = "agent.learned.checkpoint" if kind == "mapper" else "agent.correction.estimator_checkpoint"
        raise UserError(f"{e} (another one: --set {key}=FILE)") from None
    return file_sha(p) + file_sha(p.with_suffix(".json"))[:16]


def _checkpoint_sha(path: str | None) -> str:
    """SHA-256 of a checkpoint file (None: the shipped one; and of the JSON config beside ours); a one-line
    error if unreadable."""
    import hashlib

    from perception.checkpoints import CheckpointError, read, resolve

    try:
        p = resolve(path)
    except CheckpointError as e:
        raise UserError(str(e)) from None
    if not p.is_file():
        raise UserError(f"checkpoint '{p}' does not exist")
    h = hashlib.sha256()
    for f in (p, p.with_suffix(".json")) if p.suffix == ".safetensors" else (p,):
        try:
            with open(f, "rb") as fh:
                for chunk in iter(lambda: fh.read(1 << 20), b""):
                    h.update(chunk)
        except OSError as e:
            raise UserError(f"cannot read checkpoint '{f}': {e.strerror}") from None
    try:  # a checkpoint that does not load is refused before anything is written
        read(p)
    except CheckpointError as e:
        raise UserError(str(e)) from None
    return h.hexdigest()
