"""Rerun logging of navigator runs: every step on the ``step`` timeline, one recording per run.

Entity paths (static things logged once per episode):

- ``world/scene`` (static): the scene mesh, world frame (habitat's, +Y up), coloured by mean albedo;
- ``world/agent`` (Transform3D) / ``world/agent/camera`` (Pinhole, OpenCV axes) / ``.../camera/rgb``;
- ``world/trajectory`` (LineStrips3D) and ``world/goal_estimate`` (Points3D) in world coordinates;
- ``goal/image`` (static per episode): the goal image;
- ``map/image``: the occupancy map as class ids (unknown / explored / obstacle / visited, colours from
  the ``map`` annotation context; every ``map_every`` steps), rows = +Z down;
  ``map/trajectory``, ``map/long_term_goal``, ``map/short_term_goal``, ``map/path``, ``map/frontiers``,
  ``map/goal_estimate`` in map pixel coordinates;
- ``plots/visibility`` and ``plots/threshold`` (Scalars): v against T;
- ``log/mode`` and ``log/action`` (TextLog): explore / seek / stop, and the action taken;
- ``perception/cross_attention`` (with ``--perception debit``): the last decoder layer's cross-attention
  over the observation (``attention_image``).

Only this package imports rerun. ``NullRecorder`` is the no-op stand-in, so logging off costs nothing.
"""

from __future__ import annotations

import math

import numpy as np

from mapping.frames import Pose2D, from_episode_frame

ACTION_NAMES = ["STOP", "MOVE_FORWARD", "TURN_LEFT", "TURN_RIGHT", "LOOK_UP", "LOOK_DOWN"]


def blueprint():
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Horizontal(
                    rrb.Spatial2DView(origin="map", name="map (the agent's)"),
                    rrb.Spatial2DView(origin="true_map", name="true map, true (red) and believed (blue) path"),
                ),
                rrb.TimeSeriesView(origin="plots", name="visibility v vs threshold T"),
            ),
            rrb.Vertical(
                rrb.Spatial2DView(origin="world/agent/camera/rgb", name="observation"),
                rrb.Spatial2DView(origin="goal", name="goal image"),
                rrb.Spatial2DView(origin="perception", name="cross-attention (DEBiT)"),
                rrb.TextLogView(origin="log", name="mode / action"),
            ),
            rrb.Spatial3DView(origin="world", name="scene"),
            column_shares=[2, 1, 2],
        ),
        collapse_panels=True,
    )


def attention_image(att: np.ndarray, obs_size: int = 112) -> np.ndarray:
    """The last decoder layer's cross-attention (N_obs x N_goal, mean over heads) as an RGB image over the
    observation: each observation patch coloured by its strongest attention weight to a goal patch (how
    sure its correspondence is), magma colour map, upsampled to the observation's size."""
    from matplotlib import colormaps

    n = int(round(np.sqrt(att.shape[0])))
    peak = att.max(1).reshape(n, n)
    peak = (peak - peak.min()) / max(float(np.ptp(peak)), 1e-9)
    rgb = (colormaps["magma"](peak)[..., :3] * 255).astype(np.uint8)
    k = max(obs_size // n, 1)
    return np.repeat(np.repeat(rgb, k, 0), k, 1)


class NullRecorder:
    """Logging off."""

    def begin_episode(self, index, env, agent, cfg) -> None:
        pass

    def log_step(self, step, obs, info, agent, action) -> None:
        pass

    def end_episode(self, record) -> None:
        pass

    def close(self) -> None:
        pass


class RerunRecorder:
    """Writes a .rrd file (``path``) and/or spawns a viewer (``spawn``). Episodes follow each other on the
    ``step`` timeline (``episode`` timeline = episode index)."""

    def __init__(
        self, path: str | None = None, spawn: bool = False, application_id: str = "ans-debit", map_every: int = 1
    ):
        import rerun as rr

        self.rr = rr
        self.rec = rr.RecordingStream(application_id)
        if path:
            self.rec.save(str(path), default_blueprint=blueprint())
        if spawn:
            self.rec.spawn(default_blueprint=blueprint())
        self.map_every = map_every
        self.global_step = 0
        self.traj_world: list = []

    def begin_episode(self, index, env, agent, cfg) -> None:
        rr = self.rr
        self.index = index
        self.env = env
        self.agent = agent
        self.cfg = cfg
        self.traj_world = []
        self.rec.set_time("episode", sequence=int(index))
        self.rec.set_time("step", sequence=self.global_step)
        sc = env.scene
        colors = np.array([m.texture.reshape(-1, 3).mean(0) for m in sc.materials], np.uint8)[sc.tri_material]
        self.rec.log(
            "world/scene",
            rr.Mesh3D(
                vertex_positions=sc.vertices, triangle_indices=sc.triangles, vertex_colors=np.repeat(colors, 3, axis=0)
            ),
            static=False,
        )
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Y_UP, static=True)
        self.rec.log(
            "map",
            rr.AnnotationContext(
                [
                    (0, "unknown", (128, 128, 128)),
                    (1, "explored", (235, 235, 225)),
                    (2, "obstacle", (40, 40, 60)),
                    (3, "visited", (120, 170, 255)),
                ]
            ),
            static=True,
        )
        self.rec.log(
            "true_map",
            rr.AnnotationContext([(0, "free", (235, 235, 225)), (1, "obstacle", (40, 40, 60))]),
            static=True,
        )
        self.true_traj: list = []
        self.true_spec = None
        self.rec.log("goal/image", rr.Image(env._goal_frame.rgb))
        g = env.episode.goal_pose
        self.rec.log(
            "world/goal_true",
            rr.Points3D([[g.x, env.grid.floor_y + 0.05, g.z]], colors=[[0, 200, 0]], radii=0.15, labels=["goal"]),
        )
        self.rec.log(
            "log/mode",
            rr.TextLog(
                f"episode {index} ({env.episode.episode_id}, {env.episode.scene_id}, {env.episode.difficulty}) starts",
                level="INFO",
            ),
        )

    def _map_image(self, agent) -> np.ndarray:
        """Map classes (uint8, one byte a cell): 0 unknown, 1 explored, 2 obstacle, 3 visited."""
        m = agent.map
        img = np.zeros(m.obstacle.shape, np.uint8)
        img[m.explored > 0.5] = 1
        img[m.obstacle > 0.5] = 2
        img[m.data[3] > 0.5] = 3
        return img

    def log_step(self, step, obs, info, agent, action) -> None:
        rr = self.rr
        self.rec.set_time("step", sequence=self.global_step)
        self.global_step += 1
        env = self.env
        # agent camera in the world
        T = env._cam_T()
        self.rec.log("world/agent", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
        cam = env.camera
        f = cam.width_px / 2 / math.tan(math.radians(cam.hfov_deg) / 2)
        self.rec.log(
            "world/agent/camera",
            rr.Pinhole(
                focal_length=f,
                width=cam.width_px,
                height=cam.height_px,
                camera_xyz=rr.ViewCoordinates.RDF,
                image_plane_distance=0.3,
            ),
        )
        self.rec.log("world/agent/camera/rgb", rr.Image(obs["rgb"]).compress(jpeg_quality=90))
        p = info["agent_pose"]
        self.traj_world.append([p[0], env.grid.floor_y + 0.05, p[1]])
        self.rec.log("world/trajectory", rr.LineStrips3D([self.traj_world], colors=[[255, 80, 80]]))
        name = ACTION_NAMES[int(action)] if 0 <= int(action) < len(ACTION_NAMES) else str(action)
        mode = str(getattr(getattr(agent, "mode", None), "value", "oracle"))
        self.rec.log("log/action", rr.TextLog(f"step {step}: {mode} -> {name}"))
        if hasattr(agent, "map"):
            self._log_agent(agent, step)

    def _log_agent(self, agent, step) -> None:
        rr = self.rr
        if step % self.map_every == 0:
            self.rec.log("map/image", rr.SegmentationImage(self._map_image(agent)))
        spec = agent.map.spec

        def px(x, z):
            return [(x - spec.origin_x) / spec.resolution_m, (z - spec.origin_z) / spec.resolution_m]

        traj = [px(x, z) for x, z in agent.trajectory]
        self.rec.log("map/trajectory", rr.LineStrips2D([traj], colors=[[255, 60, 60]]))
        # the evaluator's view beside it: the scene's true obstacles on the agent's map grid, the true path
        # (red) and the path the agent believes it took (blue); their gap is the localisation drift
        if getattr(self, "true_spec", None) != spec:  # the truth changes only when the map grows
            from ans_debit.privileged import EnvPrivileged

            self.true_spec = spec
            truth = EnvPrivileged(self.env).obstacle_map(spec)
            self.rec.log("true_map/image", rr.SegmentationImage(truth.astype(np.uint8)))
        t = self.env.episode_frame_pose()
        self.true_traj.append((t.x, t.z))  # episode frame: the map may grow, so pixels are made at each step
        true_px = [px(x, z) for x, z in self.true_traj]
        self.rec.log("true_map/true_path", rr.LineStrips2D([true_px], colors=[[230, 40, 40]]))
        self.rec.log("true_map/believed_path", rr.LineStrips2D([traj], colors=[[40, 90, 230]]))
        if agent.ltg is not None:
            self.rec.log(
                "map/long_term_goal",
                rr.Points2D(
                    [[agent.ltg[1] + 0.5, agent.ltg[0] + 0.5]], colors=[[255, 160, 0]], radii=4, labels=["LTG"]
                ),
            )
        else:
            self.rec.log("map/long_term_goal", rr.Clear(recursive=False))
        plan = agent.last_plan
        if plan is not None:
            r, c = plan.short_term_goal
            self.rec.log("map/short_term_goal", rr.Points2D([[c + 0.5, r + 0.5]], colors=[[0, 200, 255]], radii=2.5))
            if plan.reachable:
                path = agent.planner.path(plan, agent._cell(agent.last_pose))
                self.rec.log("map/path", rr.LineStrips2D([path[:, ::-1] + 0.5], colors=[[0, 200, 255]]))
        fr = agent.policy.last_frontiers
        if fr is not None:
            ys, xs = np.nonzero(fr[::2, ::2])
            self.rec.log(
                "map/frontiers",
                rr.Points2D(np.stack([xs * 2 + 0.5, ys * 2 + 0.5], -1), colors=[[255, 0, 255]], radii=0.8),
            )
        if agent.fused is not None:
            gx, gz = float(agent.fused[0]), float(agent.fused[1])
            self.rec.log(
                "map/goal_estimate", rr.Points2D([px(gx, gz)], colors=[[0, 220, 0]], radii=4, labels=["goal?"])
            )
            wx, wz, _ = from_episode_frame(self.env.start_pose, Pose2D(gx, gz, 0.0))
            self.rec.log(
                "world/goal_estimate",
                rr.Points3D([[wx, self.env.grid.floor_y + 0.1, wz]], colors=[[0, 220, 0]], radii=0.12),
            )
        att = getattr(agent.perception, "attention", None)
        if att is not None:
            self.rec.log("perception/cross_attention", rr.Image(attention_image(att, obs_size=112)))
        v = agent.last_rpev.v if agent.last_rpev is not None else float("nan")
        self.rec.log("plots/visibility", rr.Scalars(float(v)))
        self.rec.log("plots/threshold", rr.Scalars(float(agent.config.switch.threshold)))
        mode = agent.mode.value
        self.rec.log("log/mode", rr.TextLog(mode, level="WARN" if mode != "explore" else "INFO"))

    def end_episode(self, record) -> None:
        rr = self.rr
        msg = (
            f"episode {record['index']} ends: success {record['success']:.0f}, SPL {record['spl']:.3f}, "
            f"steps {record['steps']}, switch step {record['switch_step']}"
        )
        self.rec.log("log/mode", rr.TextLog(msg, level="INFO"))
        self.rec.log("map/goal_estimate", rr.Clear(recursive=False))

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()
