"""Rerun logging of navigator runs: one recording per episode, each on its own ``step`` timeline.

A run recorded with ``--rrd FOLDER`` writes ``FOLDER/episode-NNN.rrd`` (one rerun recording per episode,
named after the episode: index, id, scene, difficulty and, once it ends, its result), ``FOLDER/index.jsonl``
(a line per finished episode: its file, result, switch step and size) and ``FOLDER/README.md`` (that
index as a table, with the commands that open it). ``rerun FOLDER/*.rrd`` opens every episode in one
viewer (the recordings list on the left switches between them); ``rerun FOLDER/episode-003.rrd`` opens
one, and step 40 of it is step 40 on its ``step`` timeline.

Entity paths (per episode recording; static = logged once):

- ``episode`` (static TextDocument): the episode's id, scene, difficulty, start distance, then its result;
- ``world`` (static): habitat's +Y-up frame; ``world/scene`` the scene mesh without its ceiling, coloured
  by mean albedo; ``world/goal`` the true goal; ``world/agent`` (Transform3D) / ``world/agent/camera``
  (Pinhole) / ``.../camera/rgb`` (JPEG); ``world/agent_base`` (the agent on the floor, no rotation: the
  3-D view's origin, so its eye follows the agent from above and behind); ``world/trajectory/pNNN``,
  ``world/goal_estimate``;
- ``goal/image`` (static): the goal image;
- ``map/tiles/rRRRcCCC``: the agent's map cropped to the region in use (``viz.mapview.crop_window``) in
  tiles of 2 m (40 x 40 cells): its cell classes as SegmentationImages (one byte a cell) coloured by the
  static ``map`` annotation context (``viz.mapview.PALETTE``); a tile is logged again only when one of
  its cells changed (at most every ``map_every`` steps);
  ``map/trajectory``, ``map/agent``, ``map/path``, ``map/short_term_goal``, ``map/long_term_goal``,
  ``map/goal_estimate`` and ``map/goal`` (the true goal, the evaluator's) in the crop's pixel coordinates
  (each path as pieces of 50 points, ``.../pNNN``, only the growing piece logged again);
- ``true_map/image`` (logged when the crop or the map changes), ``true_map/true_path``,
  ``true_map/believed_path``, ``true_map/agent``, ``true_map/goal``: the evaluator's view on the same
  crop: the scene's true obstacles, the true path and the path the agent believes it took;
- ``plots/visibility/{v,T,switch}``: v against the threshold T, the switch marked (``v_verify``: the look
  before STOP's verifier, at the views it judged, with ``agent.debit.verify_checkpoint``); ``plots/distance/
  {planner_target_m,goal_geodesic_m}``: the planner's distance to its current target and the true
  geodesic distance to the goal;
- ``mode`` (StateChange): explore / seek / stop as coloured lanes;
- ``log/step`` and ``log/episode`` (TextLog): one line a step (mode, action, v, distances) and the
  episode's events (start, switch, stop, end);
- ``perception/cross_attention`` (with ``--perception debit``): the last decoder layer's cross-attention
  over the observation (``attention_image``).

Only this package imports rerun. ``NullRecorder`` is the no-op stand-in, so logging off costs nothing.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

from mapping.frames import Pose2D, from_episode_frame, to_episode_frame

from .mapview import CLASSES, LEGEND, PALETTE, belief_contours, crop_window, map_classes

ACTION_NAMES = ["STOP", "MOVE_FORWARD", "TURN_LEFT", "TURN_RIGHT", "LOOK_UP", "LOOK_DOWN"]
MODE_COLORS = {"explore": 0x3C8CDCFF, "seek": 0xF0A000FF, "stop": 0xDC3C3CFF, "oracle": 0x909090FF}
CEILING_ABOVE_FLOOR_M = 2.0
"""Triangles wholly above this height are left out of the 3-D view, so it can look down into the rooms."""

CROP_MARGIN_M, CROP_MIN_M, CROP_SNAP_M = 1.5, 8.0, 2.0
PATH_PIECE = 50
"""Points a logged piece of a path holds (a path is re-logged only in its last piece as it grows)."""
TILE_OVERLAP = 2
"""Cells by which a map tile overlaps its right and lower neighbours (a cell can be under a screen pixel)."""
BATCH_SECONDS = 2.0
FLUSH_TIMEOUT_S = 30.0
"""A viewer that went away (--spawn) cannot hold the run: the end of an episode waits at most this long."""

# the layout (shares of the viewer's width and of each column's height); viz.webview finds the panels by them
COLUMN_SHARES = [5.0, 2.0, 4.0]
MAP_COLUMN_ROWS = [4.0, 2.0, 2.0, 1.4]  # maps | visibility plot | distance plot | mode lanes
IMAGE_COLUMN_ROWS = [1.0, 1.0, 1.0]  # observation | goal image | cross-attention
SCENE_COLUMN_ROWS = [2.4, 4.5, 3.0]  # episode | 3-D scene | text log


def blueprint():
    import rerun.blueprint as rrb

    def lane(*views, shares):
        return rrb.Vertical(*views, row_shares=shares)

    return rrb.Blueprint(
        rrb.Horizontal(
            lane(
                rrb.Horizontal(
                    rrb.Spatial2DView(origin="map", name="agent's map (cropped to the region in use)"),
                    rrb.Spatial2DView(origin="true_map", name="true map: true path (red), believed path (blue)"),
                ),
                rrb.TimeSeriesView(origin="plots/visibility", name="visibility v, threshold T, switch"),
                rrb.TimeSeriesView(origin="plots/distance", name="distance (m): planner target, goal"),
                rrb.StateTimelineView(origin="mode", name="mode"),
                shares=MAP_COLUMN_ROWS,
            ),
            lane(
                rrb.Spatial2DView(origin="world/agent/camera/rgb", name="observation"),
                rrb.Spatial2DView(origin="goal", name="goal image"),
                rrb.Spatial2DView(origin="perception", name="cross-attention (DEBiT)"),
                shares=IMAGE_COLUMN_ROWS,
            ),
            lane(
                rrb.TextDocumentView(origin="episode", name="episode"),
                rrb.Spatial3DView(
                    origin="world/agent_base",
                    contents="/world/**",
                    name="scene (ceiling cut away)",
                    eye_controls=rrb.EyeControls3D(
                        kind=rrb.Eye3DKind.Orbital,
                        position=[0.0, 8.5, 6.0],
                        look_target=[0.0, 0.0, 0.0],
                        eye_up=[0.0, 1.0, 0.0],
                    ),
                ),
                rrb.TextLogView(
                    origin="log",
                    name="log",
                    columns=rrb.TextLogColumns(
                        # the step is the body's first column: the viewer's own step column cuts 3 digits
                        timeline_columns=[
                            rrb.components.TimelineColumn(visible=False, timeline="step"),
                            rrb.components.TimelineColumn(visible=False, timeline="log_time"),
                        ],
                        text_log_columns=[
                            rrb.components.TextLogColumn(visible=False, kind="EntityPath"),
                            rrb.components.TextLogColumn(visible=False, kind="LogLevel"),
                            rrb.components.TextLogColumn(visible=True, kind="Body"),
                        ],
                    ),
                    format_options=rrb.TextLogFormat(monospace_body=True),
                ),
                shares=SCENE_COLUMN_ROWS,
            ),
            column_shares=COLUMN_SHARES,
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed"),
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


def episode_file(index: int) -> str:
    return f"episode-{int(index):03d}.rrd"


def _fmt(v, spec="{:.2f}"):
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else spec.format(v)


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
    """Records each episode as its own rerun recording: to ``folder/episode-NNN.rrd`` (with the run-level
    ``index.jsonl`` and ``README.md``), and/or streamed to a spawned viewer (``spawn``). ``name`` prefixes
    the recordings' names (a sweep passes ``T=0.5``); ``map_every`` bounds how often the map's tiles are
    logged (a tile only when its cells changed, and at most every ``map_every`` steps)."""

    def __init__(
        self,
        folder: str | Path | None = None,
        spawn: bool = False,
        name: str = "",
        application_id: str = "ans-debit",
        map_every: int = 1,
    ):
        import rerun as rr

        self.rr = rr
        self.folder = Path(folder) if folder is not None else None
        if self.folder is not None:
            self.folder.mkdir(parents=True, exist_ok=True)
        self.spawn = spawn
        self._viewer_up = False
        self.name = name
        self.application_id = application_id
        self.map_every = max(int(map_every), 1)
        self.run_token = time.strftime("%Y%m%d-%H%M%S")
        self.rec = None

    # ------------------------------------------------------------------------------------ episodes
    def _open(self, index: int):
        rr = self.rr
        label = f"{self.name}/" if self.name else ""
        rec = rr.RecordingStream(
            self.application_id,
            recording_id=f"{label}episode-{index:03d}/{self.run_token}",
            # rows gathered for BATCH_SECONDS into one chunk per entity: a step's handful of small rows per
            # entity would otherwise each become a chunk with its own header (on disk and in the viewer)
            batcher_config=rr.ChunkBatcherConfig(flush_tick=BATCH_SECONDS, flush_num_bytes=8_000_000),
        )
        sinks = []
        if self.folder is not None:
            sinks.append(rr.FileSink(str(self.folder / episode_file(index))))
        if self.spawn:
            if not self._viewer_up:
                rr.spawn(connect=False)
                self._viewer_up = True
            sinks.append(rr.GrpcSink())
        rec.set_sinks(*sinks, default_blueprint=blueprint())
        return rec

    def _title(self, ep, result: str = "") -> str:
        head = f"{self.name} " if self.name else ""
        return f"{head}ep {self.index:03d} {ep.episode_id} · {ep.scene_id} · {ep.difficulty}" + (
            f" · {result}" if result else ""
        )

    def begin_episode(self, index, env, agent, cfg) -> None:
        rr = self.rr
        self.index, self.env, self.agent, self.cfg = int(index), env, agent, cfg
        self.rec = rec = self._open(self.index)
        ep = env.episode
        rec.send_recording_name(self._title(ep))
        rec.set_time("step", sequence=0)
        self.path_pieces: dict = {}
        self.tiles: dict = {}
        self.tile_spec = self.tile_origin = None
        self.map_logged_at = -(10**9)
        self.belief_logged = False
        self.rejected_logged = None
        self.rejected_count = 0
        self.rejected_hiding: list[bool] = []  # per rejected place: still hiding its sightings (reject_for_steps)
        self.true_key = None
        self.true_grid = None
        self.true_traj: list = []
        self.traj_world: list = []
        self.true_goal = to_episode_frame(env.start_pose, ep.goal_pose)  # the evaluator's, for the maps
        self.true_object = None  # Instance-ImageNav: the goal object's footprint corners, episode frame
        self.last_mode = None
        self.switch_logged = False
        self._episode_doc(ep, None)
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Y_UP, static=True)
        sc = env.scene
        colors = np.array([m.texture.reshape(-1, 3).mean(0) for m in sc.materials], np.uint8)[sc.tri_material]
        keep = sc.vertices[sc.triangles][:, :, 1].min(1) < env.grid.floor_y + CEILING_ABOVE_FLOOR_M
        tris = sc.triangles[keep]
        rec.log(
            "world/scene",
            rr.Mesh3D(
                vertex_positions=sc.vertices[tris.reshape(-1)],
                triangle_indices=np.arange(tris.size, dtype=np.uint32).reshape(-1, 3),
                vertex_colors=np.repeat(colors[keep], 3, axis=0),
            ),
            static=True,
        )
        g = ep.goal_pose
        label = "goal camera (true)" if ep.is_instance else "goal (true)"
        rec.log(
            "world/goal",
            rr.Points3D([[g.x, env.grid.floor_y + 0.05, g.z]], colors=[PALETTE["goal"]], radii=0.2, labels=[label]),
            static=True,
        )
        if ep.is_instance:  # the goal object: its box in the world, its footprint on both maps
            obj = sc.objects[int(ep.goal_object_id)]
            lo, hi = np.asarray(obj.lo, float), np.asarray(obj.hi, float)
            rec.log(
                "world/goal_object",
                rr.Boxes3D(
                    centers=[(lo + hi) / 2],
                    half_sizes=[(hi - lo) / 2],
                    colors=[PALETTE["goal_object"]],
                    labels=[f"goal object (true): {ep.goal_object_category}"],
                ),
                static=True,
            )
            corners = [(lo[0], lo[2]), (hi[0], lo[2]), (hi[0], hi[2]), (lo[0], hi[2]), (lo[0], lo[2])]
            self.true_object = [to_episode_frame(env.start_pose, Pose2D(x, z, 0.0))[:2] for x, z in corners]
        cam = env.camera
        f = cam.width_px / 2 / math.tan(math.radians(cam.hfov_deg) / 2)
        rec.log(
            "world/agent/camera",
            rr.Pinhole(
                focal_length=f,
                width=cam.width_px,
                height=cam.height_px,
                camera_xyz=rr.ViewCoordinates.RDF,
                image_plane_distance=0.4,
                color=PALETTE["agent"],
                line_width=0.02,
            ),
            static=True,
        )
        rec.log("world/agent_base", rr.ViewCoordinates.RIGHT_HAND_Y_UP, static=True)
        rec.log(
            "world/agent_base",
            rr.Points3D([[0.0, 0.3, 0.0]], colors=[PALETTE["agent"]], radii=0.2, labels=["agent"]),
            static=True,
        )
        rec.log("goal/image", rr.Image(env._goal_frame.rgb), static=True)
        classes = rr.AnnotationContext([(i, c, PALETTE[c]) for i, c in enumerate(CLASSES)])
        for root in ("map", "true_map"):  # static: it holds for the whole recording, whatever the viewer drops
            rec.log(root, classes, static=True)
        rec.log(
            "mode",
            rr.StateConfiguration(
                values=list(MODE_COLORS),
                labels=list(MODE_COLORS),
                colors=np.array(list(MODE_COLORS.values()), np.uint32),
            ),
            static=True,
        )
        for path, color, name in (
            ("plots/visibility/v", (60, 110, 230), "visibility v"),
            ("plots/visibility/T", (230, 140, 0), "threshold T"),
            ("plots/distance/planner_target_m", PALETTE["path"], "planner: to its target"),
            ("plots/distance/goal_geodesic_m", PALETTE["goal"], "true geodesic to the goal"),
        ):
            rec.log(path, rr.SeriesLines(colors=[color], names=[name], widths=[2.0]), static=True)
        rec.log(
            "plots/visibility/switch",
            rr.SeriesPoints(colors=[(220, 40, 40)], names=["switch"], markers=["diamond"], marker_sizes=[8.0]),
            static=True,
        )
        rec.log(
            "plots/visibility/v_verify",
            rr.SeriesPoints(
                colors=[(40, 160, 90)], names=["the look's verifier v"], markers=["circle"], marker_sizes=[4.0]
            ),
            static=True,
        )
        self.cur_step = 0
        self._event(
            f"start: {ep.episode_id} in {ep.scene_id} ({ep.difficulty}), "
            f"{_fmt(ep.geodesic_distance, '{:.1f}')} m to the goal"
        )

    def _episode_doc(self, ep, record) -> None:
        rr = self.rr
        lines = [
            f"**{self.name + ' · ' if self.name else ''}episode {self.index}** `{ep.episode_id}` · scene "
            f"**{ep.scene_id}** · **{ep.difficulty}** · starts {_fmt(ep.geodesic_distance, '{:.2f}')} m from the "
            "goal (geodesic)",
            "",
        ]
        if record is None:
            lines.append("result: *running*")
        else:
            ok = "**success**" if record.get("success") else "**failure**"
            lines += [
                f"result: {ok} after {record.get('steps')} steps, SPL {_fmt(record.get('spl'), '{:.3f}')}, "
                f"ends {_fmt(record.get('distance_to_goal'), '{:.2f}')} m from the goal; "
                f"switch step: **{_fmt(record.get('switch_step'), '{}')}**, final mode {record.get('final_mode')}",
            ]
        lines += ["", LEGEND]
        self.rec.log("episode", rr.TextDocument("\n".join(lines), media_type=rr.MediaType.MARKDOWN), static=True)

    # ------------------------------------------------------------------------------------ steps
    def log_step(self, step, obs, info, agent, action) -> None:
        rr, rec, env = self.rr, self.rec, self.env
        rec.set_time("step", sequence=int(step))
        self.cur_step = int(step)
        T = env._cam_T()
        rec.log("world/agent", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
        p = info["agent_pose"]
        rec.log("world/agent_base", rr.Transform3D(translation=[float(p[0]), env.grid.floor_y, float(p[1])]))
        rec.log("world/agent/camera/rgb", rr.Image(obs["rgb"]).compress(jpeg_quality=85))
        pt = [float(p[0]), env.grid.floor_y + 0.05, float(p[1])]
        if not self.traj_world or self.traj_world[-1] != pt:
            self.traj_world.append(pt)
            self._log_path(
                "world/trajectory",
                self.traj_world,
                lambda xyz: rr.LineStrips3D([xyz], colors=[PALETTE["trajectory"]], radii=0.03),
                None,
            )
        name = ACTION_NAMES[int(action)] if 0 <= int(action) < len(ACTION_NAMES) else str(action)
        mode = str(getattr(getattr(agent, "mode", None), "value", "oracle"))
        if mode != self.last_mode:
            rec.log("mode", rr.StateChange(state=mode))
            if self.last_mode is not None:
                self._event(f"mode {self.last_mode} -> {mode}", "WARN")
            self.last_mode = mode
        goal_d = float(info.get("geodesic_distance", float("nan")))
        rec.log("plots/distance/goal_geodesic_m", rr.Scalars(goal_d))
        v = target_d = float("nan")
        if hasattr(agent, "map"):
            v, target_d = self._log_agent(agent, int(step))
        rec.log(
            "log/step",
            rr.TextLog(
                f"{step:>4} {mode:<7} {name:<12} v {_fmt(v):>5}  target {_fmt(target_d, '{:.1f}'):>4} m  "
                f"goal {_fmt(goal_d, '{:.1f}'):>4} m"
            ),
        )

    def _log_agent(self, agent, step) -> tuple[float, float]:
        rr, rec, env = self.rr, self.rec, self.env
        m = agent.map
        spec = m.spec
        res = spec.resolution_m

        def cell(x, z):  # (row, col), continuous, of an episode-frame point on the agent's map
            return (z - spec.origin_z) / res, (x - spec.origin_x) / res

        true_goal = self.true_goal
        pose = agent.last_pose
        points = [cell(pose.x, pose.z), cell(true_goal.x, true_goal.z)]
        if agent.ltg is not None:
            points.append((agent.ltg[0] + 0.5, agent.ltg[1] + 0.5))
        if agent.fused is not None:
            points.append(cell(float(agent.fused[0]), float(agent.fused[1])))
        known = (m.explored > 0.5) | (m.obstacle > 0.5)
        r0, r1, c0, c1 = crop_window(
            known,
            points,
            margin=int(round(CROP_MARGIN_M / res)),
            min_side=int(round(CROP_MIN_M / res)),
            snap=int(round(CROP_SNAP_M / res)),
        )

        def px(rc):  # image (x, y) in the crop
            return [rc[1] - c0, rc[0] - r0]

        if step - self.map_logged_at >= self.map_every:
            fr = agent.policy.last_frontiers
            classes = map_classes(
                m.explored, m.obstacle, m.data[3], fr if fr is not None and fr.shape == m.obstacle.shape else None
            )
            self._log_tiles(classes, spec, (r0, r1, c0, c1), int(round(CROP_SNAP_M / res)))
            self._log_belief(agent, (r0, r1, c0, c1))
            self.map_logged_at = step
        # the evaluator's view on the same crop: the scene's true obstacles on the agent's map grid
        if self.true_grid is None or self.true_grid[0] != spec:
            from ans_debit.sim.privileged import EnvPrivileged

            self.true_grid = (spec, EnvPrivileged(env).obstacle_map(spec))
        tkey = (spec, (r0, r1, c0, c1))
        if tkey != self.true_key:
            t_classes = np.where(self.true_grid[1][r0:r1, c0:c1], 2, 1).astype(np.uint8)
            rec.log("true_map/image", rr.SegmentationImage(t_classes, opacity=1.0))
            self.true_key = tkey

        def path(entity, points, color):  # points in the episode frame, made pixels only where logged
            pts = [p for k, p in enumerate(points) if k == 0 or p != points[k - 1]]
            self._log_path(
                entity,
                pts,
                lambda piece: rr.LineStrips2D(
                    [[px(cell(x, z)) for x, z in piece]], colors=[color], radii=rr.Radius.ui_points(1.5)
                ),
                (spec, r0, c0),
            )

        path("map/trajectory", agent.trajectory, PALETTE["trajectory"])
        heading = [math.cos(pose.yaw), math.sin(pose.yaw)]
        self._arrow("map/agent", px(cell(pose.x, pose.z)), heading, "agent")
        tp = env.episode_frame_pose()
        self.true_traj.append((tp.x, tp.z))
        path("true_map/true_path", self.true_traj, PALETTE["trajectory"])
        path("true_map/believed_path", agent.trajectory, PALETTE["believed_path"])
        self._arrow("true_map/agent", px(cell(tp.x, tp.z)), [math.cos(tp.yaw), math.sin(tp.yaw)], "agent (true)")
        g = px(cell(true_goal.x, true_goal.z))
        for root in ("map", "true_map"):
            rec.log(
                f"{root}/goal",
                rr.Points2D(
                    [g],
                    colors=[PALETTE["goal"]],
                    radii=rr.Radius.ui_points(7.0),
                    labels=["goal camera" if self.true_object else "goal"],
                    draw_order=30,
                ),
            )
            if self.true_object:
                rec.log(
                    f"{root}/goal_object",
                    rr.LineStrips2D(
                        [[px(cell(x, z)) for x, z in self.true_object]],
                        colors=[PALETTE["goal_object"]],
                        radii=rr.Radius.ui_points(2.0),
                        labels=["goal object (true)"],
                        draw_order=31,
                    ),
                )
        if agent.ltg is not None:
            rec.log(
                "map/long_term_goal",
                rr.Points2D(
                    [px((agent.ltg[0] + 0.5, agent.ltg[1] + 0.5))],
                    colors=[PALETTE["long_term_goal"]],
                    radii=rr.Radius.ui_points(6.0),
                    labels=["long-term goal"],
                    draw_order=28,
                ),
            )
        else:
            rec.log("map/long_term_goal", rr.Clear(recursive=False))
        plan = agent.last_plan
        target_d = float("nan")
        if plan is not None:
            target_d = float(plan.distance_cells) * res
            r, c = plan.short_term_goal
            rec.log(
                "map/short_term_goal",
                rr.Points2D(
                    [px((r + 0.5, c + 0.5))], colors=[PALETTE["path"]], radii=rr.Radius.ui_points(3.0), draw_order=27
                ),
            )
            if plan.reachable:
                route = agent.planner.path(plan, agent._cell(agent.last_pose))
                rec.log(
                    "map/path",
                    rr.LineStrips2D(
                        [[px((r + 0.5, c + 0.5)) for r, c in route]],
                        colors=[PALETTE["path"]],
                        radii=rr.Radius.ui_points(1.5),
                    ),
                )
            else:
                rec.log("map/path", rr.Clear(recursive=False))
        rec.log("plots/distance/planner_target_m", rr.Scalars(target_d))
        if agent.fused is not None:
            gx, gz = float(agent.fused[0]), float(agent.fused[1])
            rec.log(
                "map/goal_estimate",
                rr.Points2D(
                    [px(cell(gx, gz))],
                    colors=[PALETTE["goal_estimate"]],
                    radii=rr.Radius.ui_points(6.0),
                    labels=["object estimate" if getattr(agent, "object_mode", None) else "goal estimate"],
                    draw_order=29,
                ),
            )
            w = from_episode_frame(env.start_pose, Pose2D(gx, gz, 0.0))
            rec.log(
                "world/goal_estimate",
                rr.Points3D([[w.x, env.grid.floor_y + 0.1, w.z]], colors=[PALETTE["goal_estimate"]], radii=0.15),
            )
        else:
            rec.log("map/goal_estimate", rr.Clear(recursive=False))
            rec.log("world/goal_estimate", rr.Clear(recursive=False))
        att = getattr(agent.perception, "attention", None)
        if att is not None:
            # one pixel a patch (the viewer scales it to the panel): 147 bytes a step, not 37 KB
            rec.log("perception/cross_attention", rr.Image(attention_image(att, obs_size=1)))
        v = agent.last_rpev.v if agent.last_rpev is not None else float("nan")
        thr = float(agent.config.switch.threshold)
        rec.log("plots/visibility/v", rr.Scalars(float(v)))
        rec.log("plots/visibility/T", rr.Scalars(thr))
        look = getattr(agent, "look_rpevs", {}).get(agent.step_i - 1)  # (act has counted the step)
        if look is not None:  # the look before STOP's verifier judged this view (agent.debit.verify_checkpoint)
            rec.log("plots/visibility/v_verify", rr.Scalars(float(look.v)))
        if agent.switch_step is not None and not self.switch_logged:
            self.switch_logged = True
            rec.log("plots/visibility/switch", rr.Scalars(float(v) if math.isfinite(v) else thr))
            self._event(f"switch: v {_fmt(v)} >= T {thr:.2f}, the goal is seen", "WARN")
        return float(v), target_d

    def _log_belief(self, agent, window) -> None:
        """The evidence rule's goal belief over the crop as iso-lines (``map/belief``: the goal-estimate colour,
        ``viz.mapview.belief_contours``, thicker for higher levels) and the
        rejected places (``map/rejected``). Lines rather than a translucent image: rerun draws an image of
        opacity 1 over the map without blending (its transparent pixels come out black) and halves the
        tiles' opacity once another image shares their view."""
        rr, rec = self.rr, self.rec
        belief = getattr(agent, "belief", None)
        if belief is None or belief.mass.shape != agent.map.obstacle.shape:
            return
        r0, r1, c0, c1 = window
        strips = []
        if agent.config.switch.rule == "evidence":  # the paper's rule keeps no belief: no pass over the map
            strips = belief_contours(belief.mass[r0:r1, c0:c1], float(belief.mass.max()))
        if strips:
            rec.log(
                "map/belief",
                rr.LineStrips2D(
                    [line for _, line in strips],
                    colors=[PALETTE["goal_estimate"]],
                    radii=[rr.Radius.ui_points(0.75 + 1.5 * level) for level, _ in strips],
                    draw_order=15,
                ),
            )
            self.belief_logged = True
        elif self.belief_logged:
            rec.log("map/belief", rr.Clear(recursive=False))
            self.belief_logged = False
        pts = belief.rejected_points
        for x, z in pts[self.rejected_count :]:
            self._event(
                f"place rejected at x {x:.1f}, z {z:.1f} m: the look before STOP did not confirm the goal", "WARN"
            )
        self.rejected_count = len(pts)
        hiding = agent.goal.rejected_hiding()  # (an agent with a belief has its goal switch)
        for (x, z), was, now in zip(pts, self.rejected_hiding, hiding):
            if was and not now:
                self._event(
                    f"place rejected at x {x:.1f}, z {z:.1f} m hidden for "
                    f"{agent.config.switch.reject_for_steps} steps: a sighting there switches again"
                )
        self.rejected_hiding = hiding
        # in crop pixels: logged again when the crop moves too, or the marks would drift off their places
        if pts and (tuple(hiding), r0, c0) != self.rejected_logged:
            spec, res = agent.map.spec, agent.map.spec.resolution_m
            rec.log(
                "map/rejected",
                rr.Points2D(
                    [[(x - spec.origin_x) / res - c0, (z - spec.origin_z) / res - r0] for x, z in pts],
                    colors=[PALETTE["rejected" if h else "rejected_expired"] for h in hiding],
                    radii=rr.Radius.ui_points(6.0),
                    labels=["rejected" if h else "rejected, may be looked at again" for h in hiding],
                    draw_order=29,
                ),
            )
            self.rejected_logged = (tuple(hiding), r0, c0)

    def _log_tiles(self, classes: np.ndarray, spec, window, t: int) -> None:
        """The map inside ``window`` as tiles on the map's own grid of t cells (``map/tiles/rRRRcCCC``, each
        t + TILE_OVERLAP cells a side so that neighbours overlap, placed at its offset in the crop): only the
        tiles whose cells changed are logged again, a tile that leaves the window is cleared, and all of them
        when the map grows (its cells move)."""
        rr, rec = self.rr, self.rec
        r0, r1, c0, c1 = window
        if self.tile_spec != spec:
            if self.tiles:
                rec.log("map/tiles", rr.Clear(recursive=True))
            self.tiles, self.tile_spec = {}, spec
        moved = self.tile_origin != (r0, c0)
        self.tile_origin = (r0, c0)
        want = {(i, j) for i in range(r0 // t, -(-r1 // t)) for j in range(c0 // t, -(-c1 // t))}
        for key in sorted(set(self.tiles) - want):
            rec.log(f"map/tiles/r{key[0]:03d}c{key[1]:03d}", rr.Clear(recursive=False))
            del self.tiles[key]
        for i, j in sorted(want):
            # wider and taller than the grid step: the overlap hides the seams the viewer leaves between tiles
            tile = classes[i * t : (i + 1) * t + TILE_OVERLAP, j * t : (j + 1) * t + TILE_OVERLAP]
            path = f"map/tiles/r{i:03d}c{j:03d}"
            old = self.tiles.get((i, j))
            if old is None or moved:
                rec.log(path, rr.Transform3D(translation=[j * t - c0, i * t - r0, 0.0]))
            data = tile.tobytes()
            if old != data:
                rec.log(path, rr.SegmentationImage(tile, opacity=1.0))
                self.tiles[(i, j)] = data

    def _log_path(self, entity: str, points: list, make, frame) -> None:
        """A growing path as pieces of PATH_PIECE points (``entity/pNNN``, ``make(piece)`` the archetype of
        one; each piece starts at the previous one's last point): a step re-logs only the piece that grew,
        so a long episode's paths cost O(steps), not O(steps^2). All pieces are logged again when ``frame``
        (the crop, the map) changes."""
        rr, rec = self.rr, self.rec
        state = self.path_pieces.get(entity)
        if state is None or state[0] != frame:
            if state is not None:
                rec.log(entity, rr.Clear(recursive=True))
            state = (frame, [])
        logged = state[1]
        k = PATH_PIECE
        for i in range(max(1, -(-(len(points) - 1) // k))):
            piece = points[i * k : (i + 1) * k + 1]
            if i < len(logged) and logged[i] == len(piece):
                continue
            rec.log(f"{entity}/p{i:03d}", make(piece))
            if i < len(logged):
                logged[i] = len(piece)
            else:
                logged.append(len(piece))
        self.path_pieces[entity] = state

    def _event(self, text: str, level: str = "INFO") -> None:
        """A line of the episode's events in the log, after the step (the log's first column)."""
        self.rec.log("log/episode", self.rr.TextLog(f"{self.cur_step:>4} {text}", level=level))

    def _arrow(self, path, origin, heading, label) -> None:
        rr = self.rr
        k = 8.0  # cells: 40 cm at 5 cm cells
        self.rec.log(
            path,
            rr.Arrows2D(
                origins=[origin],
                vectors=[[heading[0] * k, heading[1] * k]],
                colors=[PALETTE["agent"]],
                radii=rr.Radius.ui_points(2.5),
                labels=[label],
                show_labels=False,
                draw_order=31,
            ),
        )

    def end_episode(self, record) -> None:
        rec = self.rec
        if rec is None:
            return
        ok = "success" if record.get("success") else "failure"
        self._event(
            f"end: {ok}, {record.get('steps')} steps, SPL {_fmt(record.get('spl'), '{:.3f}')}, "
            f"switch step {_fmt(record.get('switch_step'), '{}')}"
        )
        ep = self.env.episode
        self._episode_doc(ep, record)
        rec.send_recording_name(self._title(ep, ok))
        rec.flush(timeout_sec=FLUSH_TIMEOUT_S)
        rec.disconnect()
        self.rec = None
        if self.folder is not None:
            self._index(record)

    def _index(self, record) -> None:
        from ans_debit.base.rundir import atomic_write_text

        f = self.folder / episode_file(self.index)
        row = {
            "index": self.index,
            "file": f.name,
            "episode_id": record.get("episode_id"),
            "scene_id": record.get("scene_id"),
            "difficulty": record.get("difficulty"),
            "success": record.get("success"),
            "spl": record.get("spl"),
            "steps": record.get("steps"),
            "switch_step": record.get("switch_step"),
            "bytes": f.stat().st_size if f.exists() else None,
        }
        idx = self.folder / "index.jsonl"
        with open(idx, "a") as fh:
            fh.write(json.dumps(row) + "\n")
            fh.flush()
        rows: dict = {}
        for line in idx.read_text().splitlines():
            try:
                r = json.loads(line)
                rows[int(r["index"])] = r
            except (ValueError, KeyError, TypeError):
                continue  # a line cut short by a crash: the episode file is rewritten by --resume anyway
        md = [
            f"# Recording{' ' + self.name if self.name else ''}: one rerun recording per episode",
            "",
            f"Open them all in one viewer: `rerun {self.folder}/*.rrd` (the recordings list on the left",
            f"switches episodes), or one: `rerun {self.folder}/episode-000.rrd`. Each has its own `step` timeline.",
            "",
            "| episode | file | id | scene | difficulty | success | SPL | steps | switch step | MB |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        for i in sorted(rows):
            r = rows[i]
            md.append(
                f"| {i} | {r['file']} | {r['episode_id']} | {r['scene_id']} | {r['difficulty']} | "
                f"{_fmt(r['success'], '{:.0f}')} | {_fmt(r['spl'], '{:.3f}')} | {r['steps']} | "
                f"{_fmt(r['switch_step'], '{}')} | {_fmt((r['bytes'] or 0) / 1e6, '{:.2f}')} |"
            )
        atomic_write_text(self.folder / "README.md", "\n".join(md) + "\n")

    def close(self) -> None:
        if self.rec is not None:  # an episode cut short: what it logged so far stays in its file
            self.rec.flush(timeout_sec=FLUSH_TIMEOUT_S)
            self.rec.disconnect()
            self.rec = None
