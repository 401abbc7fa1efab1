"""Benchmarks that print JSON (``ans-debit bench ...``)."""

from __future__ import annotations

import json
import os
import platform
import re
import time

import numpy as np


def machine_info() -> dict:
    cpu = platform.processor() or ""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(), "platform": platform.platform()}


def bench_sim(scene_spec: str = "procedural:v1/10000", seconds: float = 3.0, width: int = 112, batch: int = 8) -> dict:
    """Frames/s of RGB + depth rendering at ``width`` x ``width`` on one process: random views of the scene
    (each frame's texels cold in the caches), an agent turning in place 10 deg a frame (its texels warm),
    batched views, and with mipmaps; plus the split of a view's time between the Embree cast, the shading
    (timed on a repeated view: warm caches) and the rest of a random view (its shading's cache misses); and
    the cast on one thread, with the frames/s that a view's whole work spread perfectly over all cores would
    reach (the bound for this cast and this shading)."""
    import open3d as o3d

    from mapping.frames import Pose2D

    from ..sim.render import CameraConfig, Renderer
    from ..sim.scenes import load_scene

    t0 = time.perf_counter()
    scene = load_scene(scene_spec)
    load_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    r = Renderer(scene)
    setup_s = time.perf_counter() - t0
    cam = CameraConfig(width_px=width, height_px=width)
    rng = np.random.default_rng(0)
    pts = scene.navgrid.sample_navigable(rng, 256)
    poses = [Pose2D(float(p[0]), float(p[1]), float(rng.uniform(-np.pi, np.pi))) for p in pts]

    def timed(fn, per_call):
        fn(0)
        n, t = 0, time.perf_counter()
        i = 0
        while time.perf_counter() - t < seconds:
            fn(i)
            n += per_call
            i += 1
        return n / (time.perf_counter() - t)

    single = timed(lambda i: r.render(poses[i % len(poses)], cam), 1)
    # an agent's frames follow each other (its textures stay in the caches): turning in place, 10 deg a frame
    spins = [Pose2D(p.x, p.z, p.yaw + np.radians(10.0) * k) for p in poses[:8] for k in range(36)]
    turning = timed(lambda i: r.render(spins[i % len(spins)], cam), 1)
    mip = Renderer(scene, mipmaps=True)
    mip_random = timed(lambda i: mip.render(poses[i % len(poses)], cam), 1)
    mip_turning = timed(lambda i: mip.render(spins[i % len(spins)], cam), 1)
    batched = timed(lambda i: r.render_batch([poses[(i * batch + k) % len(poses)] for k in range(batch)], cam), batch)
    # time split: the bare ray cast of the same rays, and the shading of its hits
    T = r.camera_pose(poses[0], cam)
    dirs = r._cam_rays(cam) @ T[:3, :3].T.astype(np.float32)
    rays = np.concatenate([np.repeat(T[None, :3, 3], len(dirs), 0), dirs], 1).astype(np.float32)
    rt = o3d.core.Tensor(rays)
    cast_fps = timed(lambda i: r._rc.cast_rays(rt), 1)
    cast1_fps = timed(lambda i: r._rc.cast_rays(rt, nthreads=1), 1)
    _, _, prim, bary, hit, back = r._hits(T[None], cam)
    shade_ms = round(1000 / timed(lambda i: r._colours(prim, bary, hit, back), 1), 3)
    return {
        "frames_per_s": round(single, 1),
        "frames_per_s_turning_in_place": round(turning, 1),
        "frames_per_s_batched": round(batched, 1),
        "frames_per_s_mipmaps": {"random_views": round(mip_random, 1), "turning_in_place": round(mip_turning, 1)},
        "batch": batch,
        "resolution": [width, width],
        "outputs": ["rgb uint8", "depth float32"],
        "time_split_ms_per_frame": {
            "embree_cast": round(1000 / cast_fps, 3),
            "shading_repeated_view": shade_ms,
            "rest_of_a_random_view": round(1000 / single - 1000 / cast_fps - shade_ms, 3),
            "embree_cast_one_thread": round(1000 / cast1_fps, 3),
        },
        # a view's work in core-milliseconds (the one-thread cast plus the rest of a render) spread perfectly
        # over the machine's cores: what no scheduling of this cast and this shading can beat
        "frames_per_s_bound_all_cores": round(
            (os.cpu_count() or 1) * 1000 / (1000 / cast1_fps + 1000 / single - 1000 / cast_fps), 1
        ),
        "scene": scene_spec,
        "triangles": int(len(scene.triangles)),
        "scene_load_s": round(load_s, 3),
        "renderer_setup_s": round(setup_s, 3),
        "open3d_threads": "all",
        "machine": machine_info(),
    }


def _start(env, agent, seed: int) -> dict:
    """Reset ``env`` (episode ``seed`` mod its size) and ``agent``; the first observation."""
    from ..agent.components import is_oracle_config
    from ..sim.privileged import EnvPrivileged

    obs, _ = env.reset(seed=seed, options={"episode_index": seed % len(env.episodes)})
    agent.reset(seed, EnvPrivileged(env) if is_oracle_config(agent.config) else None)
    return obs


def _rollout(env, agent, obs: dict, max_steps: int) -> int:
    """Step ``agent`` in ``env`` from ``obs`` for up to ``max_steps``; the steps taken."""
    for k in range(max_steps):
        obs, _, term, _, _ = env.step(agent.act({s: obs[s] for s in agent.sensors}))
        if term:
            return k + 1
    return max_steps


def _episode_state(n_steps: int = 150, mapper: str = "depth", pose: str = "gt"):
    """An ANS agent after ``n_steps`` steps of a val episode (a realistic map to plan on)."""
    from ..agent.config import AgentConfig
    from ..agent.navigator import ANSAgent
    from ..runs.episode_sets import stratified_order
    from ..sim.envs import ImageNavEnv, shipped_episodes

    ep = stratified_order(shipped_episodes("val"))[3]
    env = ImageNavEnv(episodes=[ep], depth_sensor=True)
    agent = ANSAgent(AgentConfig(mapper=mapper, pose=pose))
    _rollout(env, agent, _start(env, agent, 0), n_steps)
    return env, agent


def bench_planner(repeats: int = 30) -> dict:
    """Milliseconds per FMM plan on a map from a real episode, whole map vs a window around agent and goal,
    for goals 1, 3 and 6 m away."""
    from dataclasses import replace

    from planning.fmm import FMMPlanner

    env, agent = _episode_state()
    m = agent.map
    cell = agent._cell(agent.last_pose)
    free = np.argwhere((m.explored > 0.5) & (m.obstacle < 0.5))
    out = {}
    rng = np.random.default_rng(0)
    for dist_m in (1.0, 3.0, 6.0):
        d = np.hypot(free[:, 0] - cell[0], free[:, 1] - cell[1]) * m.spec.resolution_m
        k = int(np.argmin(np.abs(d - dist_m) + rng.random(len(d)) * 1e-6))
        goal = free[k][None]
        row = {}
        for name, use_window in (("full_map", False), ("window", True)):
            pl = FMMPlanner(
                replace(agent.config.planner, use_window=use_window),
                m.spec.shape,
                m.spec.resolution_m,
                agent.config.turn_angle_deg,
            )
            first = pl.plan(m.obstacle, cell, agent.last_pose.yaw, goal, m.data[3])
            d = float(first.distance_cells)
            row["reachable"], row["distance_cells"] = first.reachable, (round(d, 1) if first.reachable else None)
            t = time.perf_counter()
            for _ in range(repeats):
                pl.plan(m.obstacle, cell, agent.last_pose.yaw, goal, m.data[3])
            row[name] = round((time.perf_counter() - t) / repeats * 1000, 2)
        out[f"goal_{dist_m:.0f}m"] = row
    return {
        "ms_per_plan": out,
        "map_cells": list(m.spec.shape),
        "window_margin_cells": agent.config.planner.window_margin_cells,
        "machine": machine_info(),
    }


def _time_agent(cfg, eps, max_steps: int) -> dict:
    """One setting's steps/s over ``eps`` (after an untimed warm-up: torch imports much of itself lazily on
    the first forward pass, about 4 s here, which is start-up, not the navigator's speed), and the DEBiT
    encoder's and the learned mapper's own ms per step where the setting has them."""
    from dataclasses import replace

    from ..agent.components import DebitPerception, LearnedMapper
    from ..agent.navigator import ANSAgent
    from ..sim.envs import ImageNavEnv

    env = ImageNavEnv(episodes=eps, depth_sensor=True)
    agent = ANSAgent(replace(cfg))
    _rollout(env, agent, _start(env, agent, 0), 3)
    steps, t_total, enc_s, enc_calls, map_s, map_calls = 0, 0.0, 0.0, 0, 0.0, 0
    for i in range(len(eps)):
        obs = _start(env, agent, i)
        t = time.perf_counter()
        steps += _rollout(env, agent, obs, max_steps)
        t_total += time.perf_counter() - t
        if isinstance(agent.perception, DebitPerception):
            enc_s, enc_calls = enc_s + agent.perception.seconds, enc_calls + agent.perception.calls
        if isinstance(agent.mapper, LearnedMapper):
            map_s, map_calls = map_s + agent.mapper.seconds, map_calls + agent.mapper.calls
    out = {"steps_per_s": round(steps / t_total, 1), "steps": steps}
    if enc_calls:
        out["encoder_ms_per_step"] = round(enc_s / enc_calls * 1000, 2)
    if map_calls:
        out["learned_mapper_ms_per_step"] = round(map_s / map_calls * 1000, 2)
    return out


def bench_agent(
    episodes: int = 3,
    max_steps: int = 200,
    perceptions: tuple[str, ...] = ("oracle", "debit"),
    variants: tuple[str, ...] = ("shipped",),
    batch_episodes: tuple[int, ...] = (1, 4, 16),
    batch_max_steps: int = 100,
) -> dict:
    """Agent steps/s (simulator step + mapping + perception + planning) on val episodes: the true map and
    pose, the depth mapper with odometry and the learned mapper with corrected pose under the oracle, the
    default pipeline (learned mapper, corrected pose, shipped DEBiT), and the depth mapper with odometry under each
    other perception. DEBiT is timed per variant (``shipped``: the shipped encoder; a variant name: random
    weights of that size, as the time does not depend on them), with and without the goal-token cache, and
    its encoder's own ms per step is reported beside the navigator's steps/s. ``batch_episodes``: the default
    pipeline with that many episodes in lockstep (``bench_lockstep``, on max(K) episodes of at most
    ``batch_max_steps`` steps; empty: not timed)."""
    import tempfile

    from ..agent.config import AgentConfig, DebitPerceptionConfig
    from ..runs.episode_sets import stratified_order
    from ..sim.envs import shipped_episodes

    eps = stratified_order(shipped_episodes("val"))[:episodes]
    settings = [("gt_map_gt_pose_oracle", AgentConfig(mapper="gt", pose="gt", perception="oracle"))]
    depth_odo = dict(mapper="depth", pose="odometry")
    settings.append(("depth_map_odometry_pose_oracle", AgentConfig(perception="oracle", **depth_odo)))
    settings.append(("learned_map_corrected_pose_oracle", AgentConfig(perception="oracle")))
    tmp = tempfile.TemporaryDirectory()
    for p in perceptions:
        if p == "matching":
            settings.append(("depth_map_odometry_pose_matching", AgentConfig(perception="matching", **depth_odo)))
        elif p == "debit":
            import torch

            from perception.checkpoints import save, shipped
            from perception.config import variant
            from perception.model import Binocular

            for v in variants:
                if v == "shipped":
                    path = str(shipped())
                else:
                    torch.manual_seed(0)
                    path = f"{tmp.name}/{v}.safetensors"
                    save(Binocular(variant(v)), path)
                for cache in (True, False):
                    cfg = AgentConfig(
                        perception="debit", debit=DebitPerceptionConfig(checkpoint=path, cache_goal=cache), **depth_odo
                    )
                    settings.append((f"depth_map_odometry_pose_{v}_{'cached' if cache else 'uncached'}_goal", cfg))
                if v == "shipped":  # the default pipeline: no depth, no ground truth
                    settings.append(("learned_map_corrected_pose_shipped_debit (default)", AgentConfig()))
    res = {name: _time_agent(cfg, eps, max_steps) for name, cfg in settings}
    for v in variants if "debit" in perceptions else ():
        a = res[f"depth_map_odometry_pose_{v}_cached_goal"]["encoder_ms_per_step"]
        b = res[f"depth_map_odometry_pose_{v}_uncached_goal"]["encoder_ms_per_step"]
        res[f"{v}_goal_cache_speedup_on_the_encoder"] = round(b / a, 2)
    tmp.cleanup()
    out = {"agent_steps_per_s": res}
    if batch_episodes:
        out["lockstep_default_pipeline"] = bench_lockstep(batch_episodes, max(batch_episodes), batch_max_steps)
    return {**out, "machine": machine_info()}


def bench_lockstep(ks: tuple[int, ...] = (1, 4, 16), episodes: int = 16, max_steps: int = 100) -> dict:
    """The default pipeline's steps/s with K episodes in lockstep (``ans_debit.runs.batching``), the same val
    episodes for every K (their scenes loaded before the clock starts); each K's records are compared with
    K = 1's (they must be identical), and which batch sizes the networks ran batched is reported."""
    from dataclasses import replace

    from ..runs.batching import Batcher
    from ..runs.config import RunConfig
    from ..runs.runner import resolve, run_lockstep
    from ..sim.scenes import keep_at_least, load_scene

    base = RunConfig()
    cfg = replace(
        base, episodes=replace(base.episodes, num_episodes=episodes), env=replace(base.env, max_steps=max_steps)
    )
    cfg, eps = resolve(cfg)
    todo = list(enumerate(eps))
    scene_ids = {e.scene_id for e in eps}
    keep_at_least(len(scene_ids) + max(ks))
    for sid in scene_ids:
        load_scene(sid, up=cfg.episodes.up, scenes_dir=cfg.episodes.scenes_dir)
    warm = replace(cfg, env=replace(cfg.env, max_steps=3))  # torch's lazy start-up, outside the clock
    list(run_lockstep(warm, todo[:2], 2))
    res, ref = {}, None
    for k in ks:
        b = Batcher()
        t = time.perf_counter()
        recs = list(run_lockstep(cfg, todo, k, b))
        dt = time.perf_counter() - t
        steps = sum(r["steps"] for r in recs)
        ref = recs if ref is None else ref
        res[str(k)] = {
            "steps_per_s": round(steps / dt, 1),
            "steps": steps,
            "seconds": round(dt, 2),
            "detector_ms_per_step": round(b.seconds["perception"] / steps * 1000, 2),
            "mapper_ms_per_step": round(b.seconds["mapper"] / steps * 1000, 2),
            "records_identical_to_first_k": recs == ref,
            "batched_sizes": b.trusted(),
        }
    k0 = str(ks[0])
    for k in ks[1:]:
        res[str(k)]["speedup_over_k" + k0] = round(res[str(k)]["steps_per_s"] / res[k0]["steps_per_s"], 2)
    return {"episodes": len(eps), "max_steps": max_steps, "by_k": res}


def recording_sizes(folder) -> dict:
    """Per episode file of a recording folder: its steps (rows on ``world/agent``), its size on disk and
    decoded (the Arrow data a viewer holds: the sum over its chunks), and the decoded size by entity."""
    from pathlib import Path

    from rerun.chunk import RrdReader

    out = {}
    for f in sorted(Path(folder).glob("episode-*.rrd")):
        by_entity: dict[str, int] = {}
        steps = 0
        for ch in RrdReader(str(f)).stream():
            b = ch.to_record_batch()
            by_entity[ch.entity_path] = by_entity.get(ch.entity_path, 0) + b.nbytes
            if ch.entity_path == "/world/agent" and "step" in b.schema.names:
                steps += b.num_rows
        out[f.name] = {"steps": steps, "file_bytes": f.stat().st_size, "decoded_bytes": sum(by_entity.values())}
        out[f.name]["decoded_bytes_by_entity"] = by_entity
    return out


def bench_recording(episodes: int = 2, max_steps: int = 500, split: str = "val") -> dict:
    """What ``--rrd`` costs with the default navigator: MB per 100 steps on disk and decoded (what the
    viewer, the browser's included, holds in memory), the largest entities, and seconds per step with and
    without the recorder on the same episodes."""
    import tempfile
    from pathlib import Path

    from viz.recorder import RerunRecorder

    from ..base.configtools import with_value
    from ..runs.config import RunConfig
    from ..runs.runner import run_episodes

    cfg = with_value(RunConfig(), "episodes.num_episodes", episodes)
    cfg = with_value(with_value(cfg, "episodes.split", split), "env.max_steps", max_steps)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        # untimed warm-up: the first run pays torch's lazy imports and the checkpoints' loading
        warm = with_value(with_value(cfg, "episodes.num_episodes", 1), "env.max_steps", 3)
        run_episodes(warm, tmp / "warm", recorder_factory=lambda: RerunRecorder(tmp / "warm-rec"), show_progress=False)
        t = time.perf_counter()
        plain = run_episodes(cfg, tmp / "plain", show_progress=False)
        t_plain = time.perf_counter() - t
        t = time.perf_counter()
        rec = run_episodes(
            cfg, tmp / "rec", recorder_factory=lambda: RerunRecorder(tmp / "recording"), show_progress=False
        )
        t_rec = time.perf_counter() - t
        files = recording_sizes(tmp / "recording")
    steps = sum(f["steps"] for f in files.values())
    mb = 1e6
    entity: dict[str, int] = {}
    for f in files.values():
        for k, v in f.pop("decoded_bytes_by_entity").items():
            # the map's tiles as one, and each path's pieces as one
            k = "/map/tiles/*" if k.startswith("/map/tiles/") else re.sub(r"/p\d{3}$", "/p*", k)
            entity[k] = entity.get(k, 0) + v
    top = sorted(entity.items(), key=lambda kv: -kv[1])[:6]
    return {
        "episodes": len(files),
        "steps": steps,
        "file_mb_per_100_steps": round(sum(f["file_bytes"] for f in files.values()) / mb / steps * 100, 3),
        "decoded_mb_per_100_steps": round(sum(f["decoded_bytes"] for f in files.values()) / mb / steps * 100, 3),
        "largest_episode": max(
            ({"file": k, **{n: v[n] for n in ("steps", "file_bytes", "decoded_bytes")}} for k, v in files.items()),
            key=lambda r: r["decoded_bytes"],
        ),
        "decoded_mb_per_100_steps_by_entity": {k: round(v / mb / steps * 100, 3) for k, v in top},
        "seconds_per_step": {"without_recorder": round(t_plain / steps, 4), "with_recorder": round(t_rec / steps, 4)},
        "same_metrics": {k: plain[k] for k in ("success_rate", "spl")} == {k: rec[k] for k in ("success_rate", "spl")},
        "machine": machine_info(),
    }


def bench_sweep(
    episodes: int = 6,
    thresholds: str = "0.1:0.9:0.1",
    max_steps: int = 1000,
    split: str = "val",
    perception: str = "debit",
    independent: bool = False,
) -> dict:
    """A forked threshold sweep (``ans_debit.runs.sweep``) against one run with the default T on the same
    episodes, one process each: wall times, their ratio, the share of steps shared and the forks; with
    ``independent`` also the sweep run one threshold after another, and whether its lines are the forked
    sweep's, byte for byte."""
    import tempfile
    from pathlib import Path

    from ..base.configtools import with_value
    from ..runs.config import RunConfig
    from ..runs.runner import run_episodes
    from ..runs.sweep import parse_thresholds, run_sweep, threshold_name

    ts = parse_thresholds(thresholds)
    cfg = with_value(RunConfig(), "episodes.num_episodes", episodes)
    cfg = with_value(with_value(cfg, "episodes.split", split), "env.max_steps", max_steps)
    cfg = with_value(cfg, "agent.perception", perception)
    out: dict = {"episodes": episodes, "thresholds": ts, "perception": perception, "max_steps": max_steps}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        warm = with_value(with_value(cfg, "episodes.num_episodes", 1), "env.max_steps", 3)
        run_episodes(warm, tmp / "warm", show_progress=False)  # untimed: lazy imports, checkpoints
        t = time.perf_counter()
        one = run_episodes(cfg, tmp / "one", show_progress=False)
        out["one_run_s"] = round(time.perf_counter() - t, 2)
        lines = (tmp / "one" / "episodes.jsonl").read_text().splitlines()
        out["one_run_steps"] = sum(json.loads(x)["steps"] for x in lines)
        out["one_run_success_rate"] = one.get("success_rate")
        t = time.perf_counter()
        st: dict = {}
        run_sweep(cfg, ts, tmp / "forked", show_progress=False, stats_out=st)
        out["forked_sweep_s"] = round(time.perf_counter() - t, 2)
        out["forked_over_one_run"] = round(out["forked_sweep_s"] / out["one_run_s"], 3)
        out.update({k: st[k] for k in ("executed_steps", "independent_steps", "forks", "replayed_steps") if k in st})
        if st.get("independent_steps"):
            out["share_of_steps_shared"] = round(1 - st["executed_steps"] / st["independent_steps"], 4)
        if independent:
            t = time.perf_counter()
            run_sweep(cfg, ts, tmp / "independent", show_progress=False, independent=True)
            out["independent_sweep_s"] = round(time.perf_counter() - t, 2)
            out["independent_over_forked"] = round(out["independent_sweep_s"] / out["forked_sweep_s"], 3)
            out["identical_lines"] = all(
                (tmp / "forked" / threshold_name(t) / "episodes.jsonl").read_bytes()
                == (tmp / "independent" / threshold_name(t) / "episodes.jsonl").read_bytes()
                for t in ts
            )
    out["machine"] = machine_info()
    return out


TRAIN_BENCH = {"mapper": ("mapper-shipped", 32), "pose": ("pose-shipped", 64), "debit": ("debit-n-shipped", 16)}
"""``bench train``: model -> (the gradient check's case of its shipped configuration, its training batch)."""


def _train_step(t, opt, batch: dict) -> None:
    import torch

    t.model.train()
    loss = t.step_loss(batch)
    opt.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(t.model.parameters(), 1.0)
    opt.step()


def bench_train(models: tuple[str, ...] = ("mapper", "pose"), steps: int = 10, threads: int = 1) -> dict:
    """Training steps/s of each model at its shipped configuration and its training command's batch size,
    on ``threads`` torch threads (the training commands use 1): forward through the real input path (uint8
    frames through the model's ``preprocess``), loss, backward, gradient clipping and the optimiser's step,
    on batches made up front, so the figure is the model's compute alone (rendering runs in worker
    processes during training). Two warm-up steps, then ``steps`` timed ones."""
    import torch

    from ..training.gradcheck import build, cases, cpu_path

    unknown = [m for m in models if m not in TRAIN_BENCH]
    if unknown:
        raise ValueError(f"unknown model '{unknown[0]}' for bench train; choose from {', '.join(TRAIN_BENCH)}")
    torch.set_num_threads(threads)
    by_name = {c.name: c for c in cases()}
    out = {"machine": {**machine_info(), **cpu_path()}, "threads": threads, "models": {}}
    for name in models:
        case_name, batch_size = TRAIN_BENCH[name]
        torch.manual_seed(0)
        t = build(by_name[case_name])
        opt = t.optimizer()
        rng = np.random.default_rng(0)
        batches = [t.batch(rng, batch_size) for _ in range(2)]

        for k in range(2):
            _train_step(t, opt, batches[k % 2])
        t0 = time.perf_counter()
        for k in range(steps):
            _train_step(t, opt, batches[k % 2])
        dt = time.perf_counter() - t0
        out["models"][name] = {
            "case": case_name,
            "batch_size": batch_size,
            "steps_per_s": round(steps / dt, 3),
            "samples_per_s": round(steps * batch_size / dt, 1),
            "ms_per_step": round(1000 * dt / steps, 1),
        }
    return out
