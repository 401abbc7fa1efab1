"""Benchmarks that print JSON (``ans-debit bench ...``)."""

from __future__ import annotations

import os
import platform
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
    """Frames/s of RGB + depth rendering at ``width`` x ``width`` on one process, single views and batched,
    plus the split between the Embree cast and the numpy shading."""
    import open3d as o3d

    from mapping.frames import Pose2D

    from .sim.render import CameraConfig, Renderer
    from .sim.scenes import load_scene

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
    batched = timed(lambda i: r.render_batch([poses[(i * batch + k) % len(poses)] for k in range(batch)], cam), batch)
    # time split: the bare ray cast of the same rays
    T = r.camera_pose(poses[0], cam)
    dirs = r._cam_rays(cam) @ T[:3, :3].T.astype(np.float32)
    rays = np.concatenate([np.repeat(T[None, :3, 3], len(dirs), 0), dirs], 1).astype(np.float32)
    rt = o3d.core.Tensor(rays)
    cast_fps = timed(lambda i: r._rc.cast_rays(rt), 1)
    return {
        "frames_per_s": round(single, 1),
        "frames_per_s_batched": round(batched, 1),
        "batch": batch,
        "resolution": [width, width],
        "outputs": ["rgb uint8", "depth float32"],
        "time_split_ms_per_frame": {
            "embree_cast": round(1000 / cast_fps, 3),
            "shading_and_rest": round(1000 / single - 1000 / cast_fps, 3),
        },
        "scene": scene_spec,
        "triangles": int(len(scene.triangles)),
        "scene_load_s": round(load_s, 3),
        "renderer_setup_s": round(setup_s, 3),
        "open3d_threads": "all",
        "machine": machine_info(),
    }
